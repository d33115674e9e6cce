"""`launch` console script (and scripts/launch.py): start the spray graph from one YAML file.

    launch                                   # src/spray_launch/config/spray_run.yaml
    launch my_graph.yaml --set method=baseline --set mode=realtime --set record=false
    launch --check                           # resolve programs and params, print the command lines, start nothing

Exit code: 0 normal end (a node with exit_ends_run finished, or Ctrl-C / SIGTERM), 1 a required node died,
2 an invalid graph, override, node parameter (a key its typed configuration does not have, a wrong type, a value
out of range: every one named on stderr) or missing program (nothing started).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path

from .graph import Graph, LaunchError, build_graph, load_graph_file, resolve_programs
from .supervisor import Supervisor, make_run_dir
from .validation import validate_parameters

DEFAULT_GRAPH = "spray_run.yaml"


def add_override_argument(parser, help: str, dest: str = "overrides") -> None:
    """The launcher's repeatable `--set KEY=VALUE` (a setting, a node field or a node parameter), as every entry
    point that builds the graph takes it."""
    parser.add_argument("--set", dest=dest, action="append", default=[], metavar="KEY=VALUE", help=help)


def find_graph(ref: str) -> Path:
    """A path, or the name of a graph file of this package's config folder (with or without .yaml)."""
    p = Path(ref).expanduser()
    if p.is_file():
        return p
    names = [ref] if ref.endswith(".yaml") else [ref + ".yaml", ref]
    dirs = [Path(__file__).resolve().parents[1] / "config"]
    dirs += [
        Path(x) / "share" / "spray_launch" / "config"
        for x in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep))
    ]
    for d in dirs:
        for n in names:
            if (d / n).is_file():
                return d / n
    raise LaunchError(f"graph file {ref!r} not found (neither a path nor in {', '.join(map(str, dirs))})")


def prepare_run(ref: str, overrides, extra=None) -> tuple[Path, Graph, Path, list]:
    """The graph file `ref` with `overrides`, checked before anything is created (programs, params files, every
    node's parameters against its typed configuration), then a new run directory and the graph substituted for
    it: (graph file, graph, run directory, the validation's warnings). `extra(raw, checked)`: more overrides that
    depend on the checked graph (the stock launch's recorder). LaunchError for anything wrong."""
    path = find_graph(ref)
    raw = load_graph_file(path)
    overrides = list(overrides)
    checked = build_graph(raw, source=path, overrides=overrides)  # validate before creating a run directory
    if extra is not None:
        overrides += list(extra(raw, checked))
        checked = build_graph(raw, source=path, overrides=overrides)
    resolve_programs(checked)  # a missing program or params file: error before anything is created
    warnings = validate_parameters(checked)  # a mistyped or unknown parameter too
    run_dir = make_run_dir(checked.settings["log_dir"], path.stem).resolve()
    return path, build_graph(raw, source=path, run_dir=run_dir, overrides=overrides), run_dir, warnings


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="launch", description="Start, supervise and stop the spray graph.", epilog=__doc__.split("\n\n")[1]
    )
    ap.add_argument("graph", nargs="?", default=DEFAULT_GRAPH, help="graph YAML file (default: %(default)s)")
    add_override_argument(
        ap,
        "override a setting (method=baseline), a node field (planner.required=false) or a "
        "parameter (simulator.seed=3, the short form of simulator.parameters.seed=3); repeatable",
    )
    ap.add_argument("--quiet", action="store_true", help="no console copy of the nodes' output")
    ap.add_argument("--check", action="store_true", help="validate and print the command lines, start nothing")
    args = ap.parse_args(argv)
    overrides = list(args.overrides) + (["quiet=true"] if args.quiet else [])
    try:
        path, graph, run_dir, _ = prepare_run(args.graph, overrides)  # the warnings: Supervisor.prepare
        sup = Supervisor(graph, run_dir)
        sup.prepare()
    except LaunchError as exc:
        print(f"launch: error: {exc}", file=sys.stderr)
        return 2
    s = graph.settings
    sup.say(
        f"graph {path}: {len(graph.nodes)} nodes, mode {s['mode']} (use_sim_time {graph.use_sim_time}), "
        f"method {s['method']}, ROS_DOMAIN_ID {s['domain_id']}, record {s['record']}"
        + (f", disabled: {', '.join(graph.disabled)}" if graph.disabled else "")
    )
    if args.check:
        for c in sup.children:
            members = f" [{', '.join(c.members)}]" if c.members else ""
            sup.say(f"{c.name}{members}: {' '.join(c.argv)}")
        sup.say(f"run directory: {run_dir}")
        return 0

    def on_signal(signum, _frame):
        sup.request_stop(f"{signal.Signals(signum).name} received")

    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, on_signal)
    result = sup.run()
    return result.code


if __name__ == "__main__":
    sys.exit(main())
