"""The benchmark with the number of arms as a factor (issue 20): the same rows, seeds and speeds with the shipped
one-arm robot and with two arms in a line (`spray_core/robot_two_arms.yaml`), in one run, beside the kinematic
ceiling of each layout (`benchmark.run_ceiling` with the robot file's arms as mounted).

    scripts/run.sh python -m spray_eval.bench_arms [--bands 0.40-0.50,0.70-0.80] [--runs 10] [--jobs 2]

Each layout is the shipped graph with `--set robot_geometry=<file>` (the closed loop then runs one chain per arm
and the crop scheduler's core between them, as the graph does); everything else is `spray_eval.benchmark`'s: its
runs (`execute`), its seeds and speeds (`make_specs`), its workers (`run_all`). Prints one table: per band and
layout, effective leaves, the ceiling at settle 0 / 0.2 s, effective / ceiling, and two arms / one arm.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

from spray_launch.cli import add_override_argument

from . import configuration
from .benchmark import DEFAULT_BANDS, _arg_type, band_label, band_mm, make_specs, parse_bands, run_all

LAYOUTS = {"1 arm": "", "2 arms": "robot_two_arms.yaml"}  # label -> robot file ('': spray_core's robot.yaml)
METHOD = "potential_field"


NO_JOLTS = {"platform": {"jolts": {"enabled": False}}}  # the same rows on a platform that does not jolt


def run_layouts(
    bands, runs: int, leaves: int, seed: int, jobs: int, overrides=(), progress=print, no_jolts: bool = False
) -> list[dict]:
    """One result per (layout, band[, row]): leaves, effective, the ceiling at each settle, hard-stop hits, runs.
    `no_jolts`: also every run on the same row without the platform's jolts (row "no jolts")."""
    specs = make_specs([METHOD], bands, runs, leaves, seed, trace=False)
    if no_jolts:
        specs += [replace(s, condition="no jolts", extra_scenario=NO_JOLTS) for s in specs]
    work = []
    for robot in LAYOUTS.values():
        configs = configuration.resolve([f"method={METHOD}", f"robot_geometry={robot}", *overrides])
        work += [(spec, configs) for spec in specs]
    cells: dict = {}
    t0 = time.perf_counter()

    def on_result(r):
        arms = r["arms"]
        layout = ("1 arm" if arms == 1 else f"{arms} arms") + (
            "" if r["spec"]["condition"] == "default" else ", no jolts"
        )
        key = (layout, r["spec"]["band"][0], r["spec"]["band"][1])
        c = cells.setdefault(
            key, {"leaves": 0, "effective": 0, "ceiling": {}, "ceiling_jolts": {}, "hard_stop_hits": 0, "runs": 0}
        )
        c["leaves"] += len(r["rows"])
        c["effective"] += sum(row["effective"] for row in r["rows"])
        for which in ("ceiling", "ceiling_jolts"):
            for settle, n in r[which].items():
                c[which][settle] = c[which].get(settle, 0) + n
        c["hard_stop_hits"] += int(r["constraints"]["hard_stop_hits"])
        c["runs"] += 1
        done = sum(x["runs"] for x in cells.values())
        progress(
            f"[{done:>3}/{len(work)}] {key[0]} {band_label(key[1:])}: {c['effective']}/{c['leaves']} effective "
            f"| {time.perf_counter() - t0:.0f} s"
        )

    run_all(work, jobs, on_result)  # results come back unordered: each says how many arms it ran with
    return [
        {"layout": k[0], "band": (k[1], k[2]), **v}
        for k, v in sorted(cells.items(), key=lambda kv: (kv[0][1], kv[0][0]))
    ]


def table(cells: list[dict]) -> str:
    """Per band and layout: effective, the kinematic ceiling (settle 0 / 0.2 s) without and with the run's jolts
    (the latter 'no jolts' rows: the same), effective / the ceiling with jolts at settle 0.2 s, vs one arm."""
    lines = [
        "| Speed (mm/s) | Arms | Effective | Ceiling, settle 0 / 0.2 s | with the jolts, 0 / 0.2 s "
        "| Effective / ceiling (jolts, 0.2 s) | vs one arm | hard-stop hits |",
        "|---|---|---|---|---|---|---|---|",
    ]
    one = {(c["band"], "no jolts" in c["layout"]): c for c in cells if c["layout"].startswith("1 arm")}
    for c in cells:
        n = c["leaves"]
        rate = 100.0 * c["effective"] / n
        ceil = [100.0 * c["ceiling"].get(x, 0) / n for x in (0.0, 0.2)]
        jolt = [100.0 * c["ceiling_jolts"].get(x, 0) / n for x in (0.0, 0.2)]
        j2 = c["ceiling_jolts"].get(0.2, 0)
        eff_ceiling = f"{c['effective'] / j2:.2f}" if j2 else "–"
        base = one.get((c["band"], "no jolts" in c["layout"]))
        vs = f"×{c['effective'] / base['effective']:.2f}" if base and base["effective"] and c is not base else "–"
        lines.append(
            f"| {band_mm(c['band'])} | {c['layout']} | {c['effective']}/{n} ({rate:.0f} %) | "
            f"{ceil[0]:.0f} % / {ceil[1]:.0f} % | {jolt[0]:.0f} % / {jolt[1]:.0f} % | {eff_ceiling} | {vs} | "
            f"{c['hard_stop_hits']} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bands", type=_arg_type(parse_bands), default=list(DEFAULT_BANDS))
    ap.add_argument("--runs", type=int, default=10, help="runs per cell (default 10)")
    ap.add_argument("--leaves", type=int, default=10, help="leaves per run (default 10)")
    ap.add_argument("--seed", type=int, default=0, help="base seed")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", default="", help="write the cells to this file")
    ap.add_argument("--no-jolts-too", action="store_true", help="also each run on its row without the jolts")
    add_override_argument(ap, "override the graph as the launcher does (both layouts); repeatable")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    cells = run_layouts(a.bands, a.runs, a.leaves, a.seed, a.jobs, a.overrides, no_jolts=a.no_jolts_too)
    print()
    print(table(cells))
    print(f"\n{len(cells)} cells, {a.runs} runs of {a.leaves} leaves each, in {time.perf_counter() - t0:.0f} s wall")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps([{**c, "band": list(c["band"])} for c in cells], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
