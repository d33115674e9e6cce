"""Print the kinematic ceiling of the spray benchmark: per speed band, the share of the benchmark's leaves the
best schedule of spray_eval.kinematic_ceiling sprays with the arm's limits along the row (instant convergence,
perfect sensing; each move between two sprays time-optimal with what the joints allow where the nozzle is,
`LineCapacity` and `MoveTimes`; each spray where the joints can follow the leaf at the platform's speed, with the
room to get up to its speed and to stop), and with 0.2 / 0.4 s of settling per leaf; with `--arms 1 2`, for one
arm and for two arms in a line (their stretches of the row `--gap` m apart). Same rows and speeds as `make bench`
(seeds, leaves). Run: scripts/run.sh python scripts/kinematic_ceiling.py [--runs 10 --leaves 10] [--arms 1 2]
[--gap 0.0]
"""

import argparse

import numpy as np

from spray_core.arm_model import QD_MAX, QDD_MAX
from spray_core.robot import RobotGeometry
from spray_eval import configuration
from spray_eval.benchmark import CEILING_SETTLES, DEFAULT_BANDS, make_specs, run_ceiling


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--leaves", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--arms", type=int, nargs="+", default=[1], help="arm counts, each a table")
    ap.add_argument("--gap", type=float, default=0.0, help="m between two arms' stretches of the row")
    args = ap.parse_args()
    configs = configuration.resolve()  # the shipped graph's values, as the benchmark's runs
    geometry = RobotGeometry.load(configs.planner.robot_geometry or None)
    waist_to_row = abs(geometry.row_y - geometry.base_from_arm[1, 3])
    print(
        "moves from the joints' capacity along the row (kinematic_ceiling.LineCapacity); the waist's limits at "
        f"the row's distance, for comparison: {QDD_MAX[0] * waist_to_row:.2f} m/s², {QD_MAX[0] * waist_to_row:.2f} "
        f"m/s (waist {QDD_MAX[0]} rad/s², {QD_MAX[0]} rad/s at {waist_to_row:.2f} m)"
    )
    for arms in args.arms:
        layout = "one arm" if arms == 1 else f"{arms} arms in a line, stretches {args.gap:g} m apart"
        print(f"\n{layout}:")
        print("| Speed (mm/s) | leaves | " + " | ".join(f"settle {s:.1f} s" for s in CEILING_SETTLES) + " |")
        print("|---|---|" + "---|" * len(CEILING_SETTLES))
        for band in DEFAULT_BANDS:
            counts, total = np.zeros(len(CEILING_SETTLES)), 0
            for spec in make_specs(["potential_field"], [band], args.runs, args.leaves, args.seed, trace=False):
                ceiling = run_ceiling(spec, configs, arms=arms, gap=args.gap)
                counts += [ceiling[s] for s in CEILING_SETTLES]
                total += spec.leaves
            lo_mm, hi_mm = round(band[0] * 1000), round(band[1] * 1000)
            print(f"| {lo_mm}–{hi_mm} | {total} | " + " | ".join(f"{100 * c / total:.0f} %" for c in counts) + " |")


if __name__ == "__main__":
    main()
