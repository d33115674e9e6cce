"""The main job: one spray run of the whole ROS graph, judged against the simulator's ground truth.

    spray_run                                   # 10 leaves, lockstep, potential_field, bag recorded
    spray_run --leaves 5 --speed 0.12 --method baseline --no-record --domain 71
    spray_run --mode realtime --leaves 2 --scenario-set row.first_leaf_x=0.6
    python -m spray_eval.spray_run --help

It runs the launcher's supervisor (spray_launch) on the graph file (default spray_launch's spray_run.yaml, which
has the evaluator node), in a new run directory `<out>/<date-time>_spray_run`; scenario overrides (--speed,
--scenario-set) go into `<run dir>/scenario.yaml`, given to the simulator as its `scenario_file` (a partial
scenario: the simulator merges it over its default). While it runs it prints each leaf's line the moment the
evaluator has settled its verdict (the evaluator's `progress.jsonl`: the same rows as results.json, printed by
the same `leaf_line`) and every few seconds a progress line (wall time, leaves judged, sim time against wall
time). When the run has ended it reads `results.json` (written by the evaluator), prints one line per leaf and a
summary, writes `report.txt`, `errors.png` and (from the bag)
`nozzle_path.png` into the run directory, and prints the bag path and the run directory.

Exit code: 0 the run completed (whatever the effectiveness); 1 it failed (a required node died, the simulator did
not finish the row, no results.json); 2 invalid options, graph or missing program (nothing started).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from pathlib import Path

import yaml

from spray_core.methods import METHODS, POTENTIAL_FIELD
from spray_launch.cli import DEFAULT_GRAPH, add_override_argument, find_graph
from spray_launch.graph import LaunchError, build_graph, load_graph_file, parse_override, resolve_programs
from spray_launch.supervisor import Supervisor, make_run_dir
from spray_launch.validation import validate_parameters

from .evaluator_node import PROGRESS_FILE, RESULTS_FILE

DEFAULT_LEAVES = 10
PROGRESS_LINE_S = 5.0  # wall s between the live progress lines


def scenario_overrides(speed: float | None, items) -> dict:
    """Nested scenario overrides from --speed (a constant speed profile) and --scenario-set a.b=value items."""
    over: dict = {}
    if speed is not None:
        if not speed > 0:
            raise LaunchError(f"--speed must be > 0 m/s, got {speed}")
        over["platform"] = {"speed_profile": {"type": "constant", "speed": float(speed)}}
    for item in items or ():
        key, value = parse_override(item)
        target = over
        parts = key.split(".")
        for p in parts[:-1]:
            target = target.setdefault(p, {})
            if not isinstance(target, dict):
                raise LaunchError(f"--scenario-set {item!r}: {p!r} is not a mapping")
        target[parts[-1]] = value
    return over


def launch_overrides(args, scenario_file: Path | None) -> list:
    over = [
        ("mode", args.mode),
        ("method", args.method),
        ("record", not args.no_record),
        ("log_dir", str(args.out)),
        ("quiet", not args.verbose),
        ("simulator.parameters.seed", int(args.seed)),
        ("simulator.parameters.num_leaves", int(args.leaves)),
    ]
    if args.domain is not None:
        over.append(("domain_id", int(args.domain)))
    if scenario_file is not None:
        over.append(("simulator.parameters.scenario_file", str(scenario_file)))
    over += [parse_override(s) for s in args.set]
    return over


def leaf_line(lf: dict) -> str:
    h = "   -   " if lf.get("max_horizontal") is None else f"{lf['max_horizontal']:.3f}"
    z = "   -   " if lf.get("max_height") is None else f"{lf['max_height']:.3f}"
    if not lf.get("sprayed"):
        h = z = "  -  "
    verdict = "effective" if lf.get("effective") else "INEFFECTIVE"
    return (
        f"leaf {lf['id']:>2}: {'sprayed    ' if lf.get('sprayed') else 'not sprayed'} "
        f"{lf.get('spray_time', 0.0):.2f} s  horizontal {h} d  height {z} h  {verdict:<11}  "
        f"{'by ' + lf['arm'] + '  ' if lf.get('arm') else ''}{lf.get('reason', '')}"
    ).rstrip()


def report_lines(results: dict, wall_s: float) -> list[str]:
    lines = [leaf_line(lf) for lf in results.get("leaves", [])]
    s = results.get("summary", {})
    status = results.get("simulator_status", {})
    margins = results.get("joint_margins", {})
    lines.append(
        f"summary: {s.get('effective', 0)}/{s.get('leaves', 0)} effective ({(s.get('effective_rate') or 0):.0%}), "
        f"{s.get('sprayed', 0)} sprayed; worst horizontal {_f(s.get('worst_horizontal'))} d, "
        f"worst height {_f(s.get('worst_height'))} h (tolerances 0.1 d, 0.05 h)"
    )
    lines.append(
        "joints: min margin to range "
        + ", ".join(f"{n} {_f(m['min_margin'])}" for n, m in margins.items())
        + f" rad; samples past the range {results.get('joint_samples_out_of_range', 0)}"
        + f"; simulator joint-limit hits {_i(status.get('joint_limit_hits'))}"
    )
    lines.append(
        f"nozzle: {results.get('counts', {}).get('nozzle_openings', 0)} openings, open without a tracked target "
        f"{results.get('nozzle_open_without_target', 0)} times "
        f"({results.get('nozzle_open_without_target_samples', 0)} of {results.get('nozzle_open_checks', 0)} "
        f"open samples)"
    )
    lines.append(
        f"run: sim {_f(status.get('sim_time'), 1)} s in {wall_s:.1f} s wall, {_i(status.get('hand_frames'))} hand "
        f"frames, {_i(status.get('commands'))} commands, {_i(status.get('lockstep_timeouts'))} lockstep timeouts; "
        f"{results.get('finished') or 'simulator did not report the end of the row'}"
    )
    return lines


class ProgressPrinter:
    """Follows the evaluator's progress file during the run and prints each settled leaf's line (`leaf_line`, as
    in the final table) and a progress line every `period` s. `poll()` once per look (the thread calls it; tests
    call it directly); whole lines only (the evaluator appends whole lines)."""

    def __init__(self, path: Path, total: int, out=None, period: float = PROGRESS_LINE_S, clock=time.monotonic):
        self.path = Path(path)
        self.total = total
        self.out = out if out is not None else sys.stdout
        self.period = period
        self.clock = clock
        self.t0 = clock()
        self._offset = 0
        self._next_line = self.t0 + period
        self.lines: dict[int, str] = {}  # leaf id -> the line printed live
        self.progress: dict = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _say(self, text: str) -> None:
        self.out.write(text + "\n")
        self.out.flush()

    def poll(self) -> None:
        try:
            with open(self.path, "rb") as f:
                f.seek(self._offset)
                chunk = f.read()
        except FileNotFoundError:
            chunk = b""
        complete = chunk[: chunk.rfind(b"\n") + 1]
        self._offset += len(complete)
        for raw in complete.splitlines():
            try:
                record = json.loads(raw)
            except ValueError:
                continue  # not ours to judge; results.json is the record
            if "leaf" in record and record["leaf"].get("id") not in self.lines:
                line = leaf_line(record["leaf"])
                self.lines[record["leaf"]["id"]] = line
                self._say(f"{self._elapsed()} {line}")
            elif "progress" in record:
                self.progress = record["progress"]
        now = self.clock()
        if now >= self._next_line:
            self._next_line = now + self.period
            self._say(self.progress_line(now))

    def _elapsed(self, now: float | None = None) -> str:
        return f"[{(self.clock() if now is None else now) - self.t0:6.1f} s]"

    def progress_line(self, now: float) -> str:
        wall = now - self.t0
        sim = self.progress.get("sim_time")
        leaves = self.progress.get("leaves") or self.total
        done = f"{len(self.lines)}/{leaves} leaves judged"
        if sim is None:
            return f"{self._elapsed(now)} {done}; no progress from the evaluator yet"
        return f"{self._elapsed(now)} {done}; sim {sim:.1f} s in {wall:.1f} s wall ({sim / max(wall, 1e-9):.2f}x)"

    def start(self) -> ProgressPrinter:
        def run():
            while not self._stop.wait(0.25):
                self.poll()

        self._thread = threading.Thread(target=run, name="progress", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.poll()  # what the evaluator wrote last

    def revised(self, results: dict) -> list[str]:
        """Leaves whose final line differs from the one printed live (the live rule should make this empty)."""
        final = {lf["id"]: leaf_line(lf) for lf in results.get("leaves", [])}
        return [
            f"{line} (printed live as: {self.lines[i]})" for i, line in final.items() if self.lines.get(i, line) != line
        ]


def _f(v, digits=3) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def _i(v) -> str:
    return "-" if v is None else f"{int(v)}"


def write_plots(results: dict, run_dir: Path, bag_dir: Path | None) -> list[Path]:
    from . import run_plots

    out = [run_plots.plot_errors(results, run_dir / "errors.png")]
    if bag_dir is not None and bag_dir.exists():
        track = run_plots.read_nozzle_track(bag_dir)
        out.append(run_plots.plot_nozzle_path(results, track, run_dir / "nozzle_path.png"))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="spray_run",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="\n\n".join(__doc__.split("\n\n")[1:]),
    )
    ap.add_argument("--leaves", type=int, default=DEFAULT_LEAVES, help="leaves in the row (default %(default)s)")
    ap.add_argument("--method", default=POTENTIAL_FIELD, choices=METHODS)
    ap.add_argument("--mode", default="lockstep", choices=("lockstep", "realtime"))
    ap.add_argument("--seed", type=int, default=0, help="scenario seed (default %(default)s)")
    ap.add_argument(
        "--speed",
        type=float,
        default=None,
        help="constant platform speed, m/s (default: the scenario's ramp to 0.15 m/s)",
    )
    ap.add_argument(
        "--scenario-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="scenario override, e.g. row.first_leaf_x=0.6 or platform.jolts.enabled=false; repeatable",
    )
    ap.add_argument("--no-record", action="store_true", help="no bag (no nozzle-path plot)")
    ap.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID (default: the environment's)")
    ap.add_argument("--graph", default=DEFAULT_GRAPH, help="graph file (default spray_launch's %(default)s)")
    ap.add_argument("--out", default="out/runs", help="where run directories are made (default %(default)s)")
    add_override_argument(ap, "launcher override (planner.servo_gain=6, method=baseline, ...); repeatable", dest="set")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("-v", "--verbose", action="store_true", help="show the launcher's and the nodes' output")
    args = ap.parse_args(argv)
    if hasattr(sys.stdout, "reconfigure"):
        sys.stdout.reconfigure(line_buffering=True)  # live through a pipe too (make demo | tee)
    if args.leaves < 1:
        ap.error("--leaves must be >= 1")
    t_wall = time.monotonic()
    try:
        path = find_graph(args.graph)
        raw = load_graph_file(path)
        scen = scenario_overrides(args.speed, args.scenario_set)
        placeholder = Path("<run_dir>/scenario.yaml") if scen else None
        checked = build_graph(raw, source=path, overrides=launch_overrides(args, placeholder))
        resolve_programs(checked)
        validate_parameters(checked)  # a mistyped --set fails here, before the run directory
        run_dir = make_run_dir(checked.settings["log_dir"], path.stem).resolve()
        scenario_file = None
        if scen:
            scenario_file = run_dir / "scenario.yaml"
            scenario_file.write_text(
                "# Scenario overrides of this run (merged over the simulator's default).\n"
                + yaml.safe_dump(scen, sort_keys=False)
            )
        graph = build_graph(raw, source=path, run_dir=run_dir, overrides=launch_overrides(args, scenario_file))
        console = sys.stdout if args.verbose else open(run_dir / "launch.log", "w")  # noqa: SIM115
        sup = Supervisor(graph, run_dir, console=console)
        sup.prepare()
    except LaunchError as exc:
        print(f"spray_run: error: {exc}", file=sys.stderr)
        return 2
    s = graph.settings
    print(
        f"spray_run: {args.leaves} leaves, {s['mode']}, {s['method']}, seed {args.seed}"
        + (f", speed {args.speed} m/s" if args.speed else "")
        + f", record {s['record']}, "
        f"ROS_DOMAIN_ID {s['domain_id']}; run directory {run_dir}",
        flush=True,
    )

    def on_signal(signum, _frame):
        sup.request_stop(f"{signal.Signals(signum).name} received")

    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    live = ProgressPrinter(run_dir / PROGRESS_FILE, args.leaves).start()
    try:
        result = sup.run()
    finally:
        live.stop()
        for sig, h in old.items():
            signal.signal(sig, h)
        if console is not sys.stdout:
            console.close()
    wall = time.monotonic() - t_wall
    results_path = run_dir / RESULTS_FILE
    if not results_path.is_file():
        print(f"spray_run: FAILED: no {results_path} ({result.reason}; logs in {run_dir / 'logs'})", file=sys.stderr)
        return 1
    results = json.loads(results_path.read_text())
    lines = report_lines(results, wall)
    for text in live.revised(results):
        print(f"spray_run: warning: verdict changed after it was printed live: {text}", file=sys.stderr)
    print("\n".join(lines))
    (run_dir / "report.txt").write_text("\n".join(lines) + "\n")
    bag_dir = Path(result.outputs["recorder.bag"]) if "recorder.bag" in result.outputs else None
    if not args.no_plots:
        try:
            for p in write_plots(results, run_dir, bag_dir):
                print(f"plot: {p}")
        except Exception as exc:  # noqa: BLE001 - a plot that fails must not hide the run's result
            print(f"spray_run: warning: plots failed: {exc}", file=sys.stderr)
    if bag_dir is not None:
        print(f"bag: {bag_dir}")
    print(f"run directory: {run_dir}")
    sim_code = result.exit_codes.get("simulator")
    if result.code != 0 or sim_code != 0 or not results.get("complete"):
        print(
            f"spray_run: FAILED: {result.reason}; simulator exit code {sim_code}; "
            f"row {'completed' if results.get('complete') else 'not completed'} (logs in {run_dir / 'logs'})",
            file=sys.stderr,
        )
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
