"""Print the kinematic ceiling of the spray benchmark: per speed band, the share of the benchmark's leaves the
greedy schedule of spray_eval.kinematic_ceiling sprays with the arm's limits along the row (instant convergence,
perfect sensing), and with 0.2 / 0.4 s of settling per leaf. Same rows and speeds as `make bench` (seeds,
leaves). Run: scripts/run.sh python scripts/kinematic_ceiling.py [--runs 10 --leaves 10]
"""

import argparse

import numpy as np

from spray_core.arm_model import QD_MAX, QDD_MAX, ArmModel
from spray_core.robot import RobotGeometry
from spray_eval import configuration
from spray_eval.benchmark import DEFAULT_BANDS, START_RAMP, _leaf_geometry, make_specs
from spray_eval.kinematic_ceiling import ArmAlongRow, greedy_sprays
from spray_planner.arm_bridge import ArmOnRobot
from spray_planner.targeting import HEIGHT_FACTOR


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--leaves", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    configs = configuration.resolve()  # the shipped graph's values, as the benchmark's runs
    geometry = RobotGeometry.load(configs.planner.robot_geometry or None)
    robot_arm = ArmOnRobot(ArmModel(), geometry.base_from_arm)
    waist_to_row = abs(geometry.row_y - geometry.base_from_arm[1, 3])
    tool_yaw = robot_arm.tool_yaw_in_arm(configs.simulator.scenario().initial_q)  # the heading the task holds
    joint_margin = configs.planner.task.joint_margin
    print(
        f"arm along the row: {QDD_MAX[0] * waist_to_row:.2f} m/s², {QD_MAX[0] * waist_to_row:.2f} m/s "
        f"(waist {QDD_MAX[0]} rad/s², {QD_MAX[0]} rad/s at {waist_to_row:.2f} m)"
    )
    print("| Speed (mm/s) | leaves | ceiling, instant convergence | settle 0.2 s | settle 0.4 s |")
    print("|---|---|---|---|---|")
    for band in DEFAULT_BANDS:
        counts, total = np.zeros(3), 0
        for spec in make_specs(["potential_field"], [band], args.runs, args.leaves, args.seed, trace=False):
            leaves = _leaf_geometry(spec, configs)
            for settle_i, settle in enumerate((0.0, 0.2, 0.4)):
                # Each leaf's own stretch (its lateral offset and spray height); the 1 s start ramp leaves the
                # platform v·ramp/2 behind a constant-speed start.
                xs, stretch = [], []
                for _, x, y, z, d in leaves:
                    window = robot_arm.reachable_window(y, z + HEIGHT_FACTOR * d, tool_yaw, joint_margin)
                    if window is not None:
                        xs.append(x + 0.5 * spec.speed * START_RAMP)
                        stretch.append(window)
                lo, hi = float(np.median([w[0] for w in stretch])), float(np.median([w[1] for w in stretch]))
                arm = ArmAlongRow(lo, hi, QDD_MAX[0] * waist_to_row, QD_MAX[0] * waist_to_row)
                counts[settle_i] += len(greedy_sprays(xs, spec.speed, arm, settle=settle))
            total += len(leaves)
        lo_mm, hi_mm = round(band[0] * 1000), round(band[1] * 1000)
        print(f"| {lo_mm}–{hi_mm} | {total} | " + " | ".join(f"{100 * c / total:.0f} %" for c in counts) + " |")


if __name__ == "__main__":
    main()
