#!/usr/bin/env python3
"""State publisher cost: the work of one /joint_states message (joint positions -> the arm's transforms -> the
TFMessage), in the node's own functions, and the share of a core it takes at the simulator's joint state rate.

    scripts/run.sh python scripts/bench_state_publisher.py [--n 5000] [--rate 125]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from builtin_interfaces.msg import Time
from rclpy.serialization import serialize_message
from spray_description.kinematic_tree import KinematicTree
from spray_description.robot_description import joint_positions, load_robot_urdf

from spray_core.arm_model import ACTIVE_JOINTS, Q_MAX, Q_MIN
from spray_core.ros.conversions import transform_stamped
from tf2_msgs.msg import TFMessage


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5000, help="joint states")
    ap.add_argument("--rate", type=float, default=125.0, help="Hz, the joint state rate (sim.yaml)")
    args = ap.parse_args()
    tree = KinematicTree.from_urdf(load_robot_urdf())
    known = set(tree.movable_joints)
    qs = np.random.default_rng(0).uniform(Q_MIN, Q_MAX, size=(args.n, 4)).tolist()
    stamp = Time(sec=1, nanosec=2)
    costs = {"transforms": [], "message": [], "serialize": []}
    for q in qs:
        t0 = time.perf_counter()
        moving = tree.moving_transforms(joint_positions(ACTIVE_JOINTS, q, known))
        t1 = time.perf_counter()
        msg = TFMessage(transforms=[transform_stamped(T, p, c, stamp) for p, c, T in moving])
        t2 = time.perf_counter()
        serialize_message(msg)  # what rclpy's publish does before handing it to DDS
        t3 = time.perf_counter()
        costs["transforms"].append(t1 - t0)
        costs["message"].append(t2 - t1)
        costs["serialize"].append(t3 - t2)
    total = np.sum([costs[k] for k in costs], axis=0)
    for name, values in (*costs.items(), ("total", total)):
        print(f"{name:>10}: median {np.median(values) * 1e6:6.1f} us, p99 {np.percentile(values, 99) * 1e6:6.1f} us")
    print(f"at {args.rate:.0f} Hz: {np.median(total) * args.rate * 100:.1f} % of a core (median)")


if __name__ == "__main__":
    main()
