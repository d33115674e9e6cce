"""The realtime benchmark: the whole ROS graph on the wall clock, as the robot runs it, beside the lockstep closed
loop on the same rows (`make bench-realtime`; `python -m spray_eval.bench_realtime --help`).

Cells: method (the improved potential field, the image-moment baseline) x speed (0.12 and 0.275 m/s by default,
constant) x condition, each `--runs` runs of `--leaves` leaves on the rows of seeds 1, 2, ... The conditions:
- `quiet`: the machine as it is (other tenants' load is printed with each run);
- `busy:N`: N busy processes (a Python loop each) beside the graph, started before the run and stopped after;
- `stall:NODE`: the graph's process NODE (a node, or a container such as `control`) stopped with SIGSTOP for
  100-300 ms at random times (every 0.5-2 s) and continued (SIGCONT), as a scheduler or a swap storm would.

Each run is `spray_run --mode realtime` (the shipped graph and configuration, with `--set` overrides passed
through, no recording), judged by its evaluator from the simulator's truth. Reported per cell, beside the
in-process lockstep closed loop on the same seeds, speed and leaves (`closed_loop.run`, the same configuration):
the effective rate; the joints' hard-stop hits, the stale commands executed and those the arm's controller refused
(the simulator's own counts: a stale command is sent more than two frame periods after its frame and does more than
brake; the simulated arm refuses them unless `--set simulator.refuse_stale_commands=false`); the hand frames dropped
(the simulator could not produce them in time) and its stalls; the end-to-end latency, the image's exposure stamp
to the arrival of the first joint command answering it at the arm (median of the runs' medians and the largest
p99); the simulator's real-time factor (sim time over wall time: 1.0 when it keeps the wall clock).

Output: `<out>/table.md`, `<out>/runs.json`; a line per run while it runs.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from spray_core.methods import BASELINE, METHODS, POTENTIAL_FIELD
from spray_core.ros.process import child_env, stop_process
from spray_launch.cli import add_override_argument

# m: the scenario's default. At 0.7 m the first leaf was a race the realtime graph lost to its own start (the first
# frames and plans of fresh processes are slow; lockstep waits for them): "never localized" in most runs
FIRST_LEAF_X = 1.2


@dataclass(frozen=True)
class RtRun:
    method: str
    speed: float
    condition: str
    seed: int
    leaves: int

    def scenario(self) -> dict:
        return {
            "row": {"num_leaves": self.leaves, "first_leaf_x": FIRST_LEAF_X},
            "platform": {"speed_profile": {"type": "constant", "speed": self.speed}},
        }


def parse_condition(text: str) -> tuple[str, str | int | None]:
    """'quiet' | 'busy:N' | 'stall:NODE' -> (kind, argument); ValueError otherwise."""
    if text == "quiet":
        return "quiet", None
    kind, _, arg = text.partition(":")
    if kind == "busy" and arg.isdigit() and int(arg) >= 1:
        return "busy", int(arg)
    if kind == "stall" and re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", arg or ""):
        return "stall", arg
    raise ValueError(f"condition {text!r} is not quiet, busy:N (N >= 1) or stall:NODE")


class Staller(threading.Thread):
    """SIGSTOP/SIGCONT of one process of the run (its pid from the launcher's log) at random times."""

    def __init__(self, launch_log_dir: Path, target: str, rng: random.Random):
        super().__init__(daemon=True)
        self.dir, self.target, self.rng = launch_log_dir, target, rng
        self.done = threading.Event()
        self.stalls: list[float] = []

    def _pid(self) -> int | None:
        for log in self.dir.glob("*_spray_run*/launch.log"):
            m = re.search(rf"started {re.escape(self.target)} \(pid (\d+)\)", log.read_text(errors="replace"))
            if m:
                return int(m.group(1))
        return None

    def run(self) -> None:
        pid = None
        while pid is None and not self.done.wait(0.2):
            pid = self._pid()
        while pid is not None and not self.done.wait(self.rng.uniform(0.5, 2.0)):
            length = self.rng.uniform(0.1, 0.3)
            try:
                os.kill(pid, signal.SIGSTOP)
                time.sleep(length)
                os.kill(pid, signal.SIGCONT)
            except ProcessLookupError:
                return
            self.stalls.append(length)


def realtime_run(run: RtRun, domain: int, out: Path, overrides: list[str], timeout: float = 300.0) -> dict:
    """One realtime spray run under its condition; its figures (results.json and the simulator's status)."""
    kind, arg = parse_condition(run.condition)
    run_out = out / "runs" / f"{run.method}_{run.speed:.3f}_{run.condition.replace(':', '-')}_{run.seed}"
    run_out.mkdir(parents=True, exist_ok=True)
    scen = run.scenario()
    argv = [
        sys.executable,
        "-m",
        "spray_eval.spray_run",
        "--mode",
        "realtime",
        "--method",
        run.method,
        "--leaves",
        str(run.leaves),
        "--seed",
        str(run.seed),
        "--speed",
        str(run.speed),
        "--no-record",
        "--no-plots",
        "--domain",
        str(domain),
        "--out",
        str(run_out),
        "--scenario-set",
        f"row.first_leaf_x={scen['row']['first_leaf_x']}",
    ]
    for o in overrides:
        argv += ["--set", o]
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(arg if kind == "busy" else 0)]
    staller = Staller(run_out, arg, random.Random(run.seed)) if kind == "stall" else None
    if staller:
        staller.start()
    load0 = os.getloadavg()[0]
    t0 = time.monotonic()
    try:
        proc = subprocess.run(argv, env=child_env(domain), capture_output=True, text=True, timeout=timeout)
        text = proc.stdout + proc.stderr
    except subprocess.TimeoutExpired as exc:
        text = f"timed out after {timeout} s: {exc}"
    finally:
        if staller:
            staller.done.set()
            staller.join(timeout=2.0)
        for hog in hogs:
            stop_process(hog, timeout=2.0)
    results_files = sorted(run_out.glob("*_spray_run*/results.json"))
    row = {
        "run": asdict(run),
        "wall": time.monotonic() - t0,
        "load": load0,
        "ok": False,
        "output": text[-2000:],
        "stalls_injected": len(staller.stalls) if staller else 0,
    }
    if not results_files:
        return row
    res = json.loads(results_files[-1].read_text())
    st = res.get("simulator_status", {})
    s = res.get("summary", {})
    row.update(
        ok=bool(res.get("complete")),
        effective=int(s.get("effective", 0)),
        leaves=int(s.get("leaves", 0)),
        sprayed=int(s.get("sprayed", 0)),
        hits=_num(st.get("joint_limit_hits")),
        stale=_num(st.get("stale_commands")),
        stale_refused=_num(st.get("stale_commands_refused", 0)),
        hand_frames=_num(st.get("hand_frames")),
        dropped=_num(st.get("hand_frames_dropped")),
        sim_stalls=_num(st.get("stalls")),
        longest_stall_ms=_num(st.get("longest_stall_ms")),
        latency_median_ms=_num(st.get("command_age_ms_median")),
        latency_p99_ms=_num(st.get("command_age_ms_p99")),
        rtf=_num(st.get("real_time_factor")),
        nozzle_without_target=int(res.get("nozzle_open_without_target", 0)),
    )
    return row


def _num(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def lockstep_reference(run: RtRun, configs) -> dict:
    """The in-process lockstep closed loop on the same row and speed, with `configs`: the configuration the graph's
    nodes get (`configuration.resolve` with this benchmark's --set overrides and the run's method)."""
    from . import closed_loop

    res = closed_loop.run(closed_loop.LoopConfig(seed=run.seed, overrides=run.scenario()), configs)
    return {"effective": int(res.summary["effective"]), "leaves": int(res.summary["leaves"])}


def _lockstep_worker(args) -> dict:
    run, configs = args
    return lockstep_reference(run, configs)


# ------------------------------------------------------------------------------------------------ the table
def cell_rows(rows: list[dict], method: str, speed: float, condition: str) -> list[dict]:
    return [
        r
        for r in rows
        if r["run"]["method"] == method and abs(r["run"]["speed"] - speed) < 1e-9 and r["run"]["condition"] == condition
    ]


def _pct(k, n) -> str:
    return f"{k}/{n} ({100.0 * k / n:.0f} %)" if n else "–"


def markdown(rows: list[dict], refs: dict, meta: dict) -> str:
    lines = [
        "# Realtime benchmark: the whole ROS graph on the wall clock",
        "",
        f"{meta['runs']} runs x {meta['leaves']} leaves per cell (seeds {meta['seeds']}), constant speed, first "
        f"leaf at {FIRST_LEAF_X} m; {len(rows)} runs in {meta['wall']:.0f} s; load average at the runs' starts "
        f"{meta['load_min']:.1f}-{meta['load_max']:.1f} (2 cores). Lockstep: the in-process closed loop on "
        "the same rows. Latency: image exposure -> the first joint command answering it at the arm "
        "(median of the runs' medians / largest p99). `python -m spray_eval.bench_realtime` "
        f"{meta['argv']}",
        "",
        "| method | speed (m/s) | condition | effective realtime | lockstep | difference (points) | hard-stop "
        "hits | stale commands executed / refused by the arm | hand frames dropped | simulator stalls | latency "
        "median / p99 (ms) | real-time factor |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for method in meta["methods"]:
        for speed in meta["speeds"]:
            for cond in meta["conditions"]:
                sel = [r for r in cell_rows(rows, method, speed, cond) if "effective" in r]
                if not sel:
                    continue
                k, n = sum(r["effective"] for r in sel), sum(r["leaves"] for r in sel)
                ref = [refs[(method, speed, r["run"]["seed"])] for r in sel]
                rk, rn = sum(x["effective"] for x in ref), sum(x["leaves"] for x in ref)
                diff = 100.0 * (k / n - rk / rn) if n and rn else float("nan")
                dropped = sum(r["dropped"] for r in sel)
                frames = sum(r["hand_frames"] + r["dropped"] for r in sel)
                med = np.nanmedian([r["latency_median_ms"] for r in sel])
                p99 = np.nanmax([r["latency_p99_ms"] for r in sel])
                lines.append(
                    f"| {method} | {speed:.3f} | {cond} | {_pct(k, n)} | {_pct(rk, rn)} | {diff:+.0f} | "
                    f"{sum(r['hits'] for r in sel):.0f} | {sum(r['stale'] for r in sel):.0f} / "
                    f"{sum(r.get('stale_refused', 0) for r in sel):.0f} | "
                    f"{dropped:.0f} of {frames:.0f} ({100.0 * dropped / max(frames, 1):.1f} %) | "
                    f"{sum(r['sim_stalls'] for r in sel):.0f} "
                    f"(longest {np.nanmax([r['longest_stall_ms'] for r in sel]):.0f} ms) | "
                    f"{med:.1f} / {p99:.1f} | {np.nanmin([r['rtf'] for r in sel]):.3f} |"
                )
    failed = [r for r in rows if not r.get("ok")]
    if failed:
        lines += [
            "",
            f"{len(failed)} run(s) did not complete: "
            + "; ".join(
                f"{r['run']['method']} {r['run']['speed']} {r['run']['condition']} seed {r['run']['seed']}"
                for r in failed
            ),
        ]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="bench_realtime",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="\n\n".join(__doc__.split("\n\n")[1:]),
    )
    ap.add_argument("--methods", default=",".join((POTENTIAL_FIELD, BASELINE)))
    ap.add_argument("--speeds", default="0.12,0.275", help="m/s, comma-separated")
    ap.add_argument(
        "--conditions", default="quiet,busy:1,stall:control", help="comma-separated: quiet, busy:N, stall:NODE"
    )
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--leaves", type=int, default=4)
    ap.add_argument("--domain", type=int, default=93)
    ap.add_argument("--out", default="out/bench_realtime")
    add_override_argument(
        ap, "launcher override for the graph and the closed loop alike (planner.servo_gain=12)", dest="set"
    )
    args = ap.parse_args(argv)
    methods = [m for m in args.methods.split(",") if m]
    if any(m not in METHODS for m in methods):
        ap.error(f"methods must be among {METHODS}")
    speeds = [float(v) for v in args.speeds.split(",") if v]
    conditions = [c for c in args.conditions.split(",") if c]
    try:
        for c in conditions:
            parse_condition(c)
    except ValueError as exc:
        ap.error(str(exc))
    seeds = list(range(1, args.runs + 1))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = [RtRun(m, v, c, s, args.leaves) for v in speeds for c in conditions for m in methods for s in seeds]
    t0 = time.monotonic()
    print(
        f"bench_realtime: {len(runs)} realtime runs ({len(methods)} methods x {len(speeds)} speeds x "
        f"{len(conditions)} conditions x {args.runs} runs), {args.leaves} leaves each; lockstep references "
        "first",
        flush=True,
    )
    import multiprocessing

    from . import configuration

    try:  # resolved once here, handed to the workers; a bad override fails before any run
        configs = {m: configuration.resolve([*args.set, f"method={m}"]) for m in methods}
    except ValueError as exc:  # LaunchError, ConfigError
        ap.error(f"invalid configuration: {exc}")
    keys = sorted({(r.method, r.speed, r.seed) for r in runs})
    ref_runs = [RtRun(m, v, "lockstep", s, args.leaves) for m, v, s in keys]
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        refs = dict(zip(keys, pool.map(_lockstep_worker, [(r, configs[r.method]) for r in ref_runs]), strict=True))
    print(f"  lockstep references done in {time.monotonic() - t0:.0f} s", flush=True)
    rows = []
    for i, run in enumerate(runs, 1):
        row = realtime_run(run, args.domain, out, args.set)
        rows.append(row)
        left = (time.monotonic() - t0) / i * (len(runs) - i)
        figures = (
            (
                f"{row.get('effective', '-')}/{row.get('leaves', '-')} effective (lockstep "
                f"{refs[(run.method, run.speed, run.seed)]['effective']}), hits {row.get('hits', '-')}, stale "
                f"{row.get('stale', '-')} (refused {row.get('stale_refused', '-')}), dropped "
                f"{row.get('dropped', '-')}, latency "
                f"{row.get('latency_median_ms', float('nan')):.1f}/{row.get('latency_p99_ms', float('nan')):.1f} "
                f"ms, load {row['load']:.1f}"
            )
            if row["ok"]
            else "FAILED: " + row["output"][-300:]
        )
        print(
            f"[{i}/{len(runs)}] {run.method} {run.speed} {run.condition} seed {run.seed}: {figures} "
            f"({row['wall']:.0f} s; about {left / 60:.1f} min left)",
            flush=True,
        )
        (out / "runs.json").write_text(json.dumps({"rows": rows}, indent=1, default=float))
    loads = [r["load"] for r in rows]
    meta = {
        "runs": args.runs,
        "leaves": args.leaves,
        "seeds": f"{seeds[0]}-{seeds[-1]}",
        "methods": methods,
        "speeds": speeds,
        "conditions": conditions,
        "wall": time.monotonic() - t0,
        "load_min": min(loads),
        "load_max": max(loads),
        "argv": " ".join(argv if argv is not None else sys.argv[1:]),
    }
    table = markdown(rows, refs, meta)
    (out / "table.md").write_text(table)
    (out / "runs.json").write_text(
        json.dumps(
            {"meta": meta, "rows": rows, "lockstep": {f"{k[0]} {k[1]} {k[2]}": v for k, v in refs.items()}},
            indent=1,
            default=float,
        )
    )
    print(table)
    return 0 if all(r.get("ok") for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
