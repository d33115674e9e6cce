# The two commands of the README: `make demo` and `make test`. Both set up first when needed.
SHELL := /bin/bash
RUN := scripts/run.sh
# Python's output unbuffered through make's pipes: a run's lines appear as they happen
export PYTHONUNBUFFERED := 1
OUT ?= out

.PHONY: setup demo test test-fast lint format paper-sim spray-run bench bench-arms ablation bench-realtime faults clean

setup:
	@scripts/setup.sh

# The main job: the simulated spray run of the whole ROS graph (10 leaves, lockstep, recorded), judged against the
# simulator's truth.
demo: setup spray-run

# The offline reproduction of the paper's simulation (Fig 7-10).
paper-sim: setup
	$(RUN) python -m spray_eval.paper_simulation --out $(OUT)/paper_sim

# One spray run of the whole ROS graph judged against the simulator's truth (options: SPRAY_RUN_ARGS="--leaves 5").
spray-run: setup
	$(RUN) python -m spray_eval.spray_run --out $(OUT)/runs $(SPRAY_RUN_ARGS)

# The paper's Table 1 in simulation and beyond (both methods, five speed bands, 10 runs x 10 leaves per cell, each
# band's kinematic ceiling), and the robustness table (harder conditions, each alone; docs/RESULTS.md §11).
bench: setup
	$(RUN) python -m spray_eval.benchmark --out $(OUT)/bench

# What each term of the improved method buys: six methods, a gain sweep, conditions (docs/RESULTS.md §8; 12-20 min).
ablation: setup
	$(RUN) python -m spray_eval.ablation --leaves 6 --gains 6,10,16 --sweep-runs 1 --runs 4 --condition-runs 2 \
		--out $(OUT)/ablation $(ABLATION_ARGS)

# The whole ROS graph in realtime under load and stalls, beside the lockstep closed loop (docs/RESULTS.md §5).
bench-realtime: setup
	$(RUN) python -m spray_eval.bench_realtime --out $(OUT)/bench_realtime $(BENCH_REALTIME_ARGS)

# One arm against two on the same rows, with and without the platform's jolts (docs/RESULTS.md §12; ~8 min).
bench-arms: setup
	$(RUN) python -m spray_eval.bench_arms --bands 0.25-0.30,0.40-0.50,0.70-0.80 --no-jolts-too \
		--json $(OUT)/bench_arms.json $(BENCH_ARMS_ARGS)

# Each fault injected mid-spray and what the arm did (docs/RESULTS.md §6).
faults: setup
	$(RUN) python -m spray_eval.faults

lint: setup
	$(RUN) ruff check src scripts tests
	$(RUN) ruff format --check src scripts tests

# Apply the formatter (the lint checks that it has nothing to change).
format: setup
	$(RUN) ruff format src scripts tests
	$(RUN) ruff check --fix src scripts tests

# The edit loop: the unit tests without the closed-loop runs (marked slow), under two minutes here.
test-fast: setup
	$(RUN) python -m pytest tests/unit -m "not slow" -q

test: setup lint
	$(RUN) python -m pytest tests

clean:
	rm -rf ros2_ws/build ros2_ws/install ros2_ws/log $(OUT)
