#!/usr/bin/env python3
"""Planner benchmark: wall time of one control step of the spray task (`SprayTask.step`, what the planner node
does per eye-in-hand frame), median, p99 and max, per task state, with two variants in the same run:

* `now` (the code as it is): the reachable window of a crop by one vectorized IK over the 5 mm sweep
  (`ArmOnRobot._window_uncached`), and plans computed as far as the servo reads them (`plan_trajectory(lazy=True)`);
* `before` (the previous code, kept here as the reference): the window by one scalar IK per sweep point
  (`ArmOnRobot.reachable`) and every plan computed to its end (up to `max_steps`) when it is made.

Both give the same decisions (the closed loop's spray results are printed for each: they must be equal); only
the cost differs. Inputs: the in-process closed loop (spray_eval.closed_loop, lockstep, the default scenario with
its obstacles) for a few seeds at one speed; the timing covers the step only (rendering and perception are not
timed). Scene-camera updates (`update_crops`) are timed too.

    scripts/run.sh python scripts/bench_planner.py [--seeds 3] [--leaves 6] [--speed 0.275]
    scripts/run.sh python scripts/bench_planner.py --compare methods [--against mpc]

`--compare methods` times the code as it is for two methods instead: the improved potential field and the
image-moment baseline (or `--against` another method of the graph's `method` setting, e.g. the constrained MPC
servo), each in its own closed loops (the arm then moves differently, so their sprays differ): the planner's
compute per frame, the part of the paper's "sampling period" that the method changes, free of the scheduling noise
of the ROS graph (scripts/measure_latency.py).
"""

from __future__ import annotations

import argparse
import time
from contextlib import contextmanager

import numpy as np

from spray_core.methods import METHODS
from spray_eval import closed_loop, configuration
from spray_planner import arm_bridge, servo, spray_task
from spray_planner.potential_field import plan_trajectory


def _scalar_window(self, y_mm, z_mm, yaw_mrad, margin_mrad):
    """The window by the definition, one scalar IK per point of the sweep (the previous implementation)."""
    xs = arm_bridge.WINDOW_SWEEP_X
    ok = [self.reachable((x, y_mm / 1e3, z_mm / 1e3), yaw_mrad / 1e3, margin_mrad / 1e3) for x in xs]
    return arm_bridge.longest_run(xs, ok)


def _complete_plan(*args, lazy=False, **kwargs):
    return plan_trajectory(*args, **kwargs)  # lazy ignored: the whole plan at once


@contextmanager
def variant(name: str):
    saved = (arm_bridge.ArmOnRobot._window_uncached, servo.plan_trajectory)
    if name == "before":
        arm_bridge.ArmOnRobot._window_uncached = _scalar_window
        servo.plan_trajectory = _complete_plan
    try:
        yield
    finally:
        arm_bridge.ArmOnRobot._window_uncached, servo.plan_trajectory = saved


@contextmanager
def timed_steps(samples: list, crop_samples: list):
    step, update = spray_task.SprayTask.step, spray_task.SprayTask.update_crops

    def timed_step(self, *a, **k):
        t0 = time.perf_counter()
        out = step(self, *a, **k)
        samples.append((self.state, time.perf_counter() - t0))
        return out

    def timed_update(self, *a, **k):
        t0 = time.perf_counter()
        out = update(self, *a, **k)
        crop_samples.append(time.perf_counter() - t0)
        return out

    spray_task.SprayTask.step, spray_task.SprayTask.update_crops = timed_step, timed_update
    try:
        yield
    finally:
        spray_task.SprayTask.step, spray_task.SprayTask.update_crops = step, update


def run_variant(name: str, args) -> dict:
    samples, crop_samples, results = [], [], []
    # a variant is a version of the code ("now", "before") or a method (with the code as it is)
    method = name if name in METHODS else "potential_field"
    code = name if name in ("now", "before") else "now"
    configs = configuration.resolve([f"method={method}"])  # the shipped graph's values
    with variant(code), timed_steps(samples, crop_samples):
        for seed in range(args.seed, args.seed + args.seeds):
            cfg = closed_loop.LoopConfig(
                seed=seed,
                overrides={
                    "row": {"num_leaves": args.leaves},
                    "platform": {"speed_profile": {"type": "ramps", "knots": [[0.0, 0.0], [1.0, args.speed]]}},
                },
            )
            res = closed_loop.run(cfg, configs)
            results.append([(lf["leaf_id"], not lf["reason"], round(lf["max_horizontal"], 6)) for lf in res.leaves])
    return {"samples": samples, "crops": crop_samples, "results": results}


def summary(values_s) -> str:
    v = np.asarray(values_s) * 1e3
    return f"median {np.median(v):6.2f}  p99 {np.percentile(v, 99):6.2f}  max {v.max():6.1f} ms  (n={v.size})"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1, help="first seed")
    ap.add_argument("--leaves", type=int, default=6)
    ap.add_argument("--speed", type=float, default=0.275, help="platform speed, m/s")
    ap.add_argument(
        "--compare",
        choices=("code", "methods"),
        default="code",
        help="code: now vs before (potential field); methods: potential field vs --against (now)",
    )
    ap.add_argument("--against", default="baseline", choices=[m for m in METHODS if m != "potential_field"])
    args = ap.parse_args(argv)
    names = ("potential_field", args.against) if args.compare == "methods" else ("now", "before")
    out = {}
    for name in names:
        out[name] = run_variant(name, args)
        steps = out[name]["samples"]
        print(f"== {name}: {args.seeds} runs x {args.leaves} leaves at {args.speed} m/s")
        print(f"  step, all states : {summary([dt for _, dt in steps])}")
        for state in sorted({s for s, _ in steps}):
            print(f"  step, {state:<11}: {summary([dt for s, dt in steps if s == state])}")
        print(f"  update_crops     : {summary(out[name]['crops'])}")
        effective = sum(e for run in out[name]["results"] for _, e, _ in run)
        print(f"  effective sprays : {effective} of {sum(len(run) for run in out[name]['results'])}")
    if args.compare == "methods":
        # All states pooled mixes in how long each method spends in each state (the baseline lags: mostly
        # TARGET); TARGET, where both servo the leaf, compares the methods' own work frame for frame.
        other = names[1]
        period = 1.0 / 30
        for label, keep in (("all states", lambda s: True), ("TARGET", lambda s: s == "TARGET")):
            pf, bl = ([dt for st, dt in out[k]["samples"] if keep(st)] for k in names)
            extra = np.median(pf) - np.median(bl)
            print(
                f"{label:>10}: potential_field / {other} median {np.median(pf) * 1e3:.2f} / "
                f"{np.median(bl) * 1e3:.2f} ms ({np.median(pf) / np.median(bl):.2f}), p99 "
                f"{np.percentile(pf, 99) / np.percentile(bl, 99):.2f}; {extra * 1e3:+.2f} ms per frame = "
                f"{extra / period:+.1%} of the {period * 1e3:.1f} ms frame period"
            )
        return 0
    now, before = ([dt for _, dt in out[k]["samples"]] for k in ("now", "before"))
    ratios = (
        np.median(before) / np.median(now),
        np.percentile(before, 99) / np.percentile(now, 99),
        max(before) / max(now),
    )
    print(f"\nratio before / now: median {ratios[0]:.2f}, p99 {ratios[1]:.1f}, max {ratios[2]:.1f}")
    same = out["now"]["results"] == out["before"]["results"]
    print(f"same spray results for both variants: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
