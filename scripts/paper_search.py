"""Search for the conditions of the paper's Fig 8 and Fig 9 in the offline reproduction (spray_eval.paper_simulation).

Fig 8: the baseline of ref. [6] takes the leaf's centroid out of the field-of-view region M (u, v ∈ [200, 800]) while
the improved method (field-of-view term only) keeps it in. Grid: the loop's latency × the baseline's own gain ×
starting offsets. Fig 9: the baseline drives the waist (q1) and the lower arm (q3) past their ranges while the
improved method (joint-limit term only) keeps every joint in range. Grid: the loop's latency × lanes (y, z of the
desired pose) × where along the lane the servo starts × starting offsets. A start counts only if it is inside every
joint range with the whole leaf in the image and its centroid inside M. Prints one table row per condition and the
representative start (Fig 8) or the worst case (Fig 9).
Run: scripts/run.sh python scripts/paper_search.py fig8|fig9
"""

import argparse
import itertools
import time
from dataclasses import replace

import numpy as np

from spray_eval import paper_simulation as ps

OFFSETS_XY = (-0.15, -0.075, 0.0, 0.075, 0.15)  # m, camera start relative to the desired pose (base_link)
OFFSETS_Z = (0.0, 0.1)
LATENCIES = (0, 1, 2, 3)  # visual cycles (0-100 ms at 30 Hz)
BASELINE_GAINS = (8.0, 4.0, 2.0, 1.5, 1.0)  # s⁻¹; 8 is the improved method's
LANES_Y = (-0.30, -0.25, -0.20, -0.15)  # m, base_link y of the desired pose at t = 0 (the crop's lane)
LANES_Z = (-0.17, -0.10, -0.03)
LANE_X = (-0.30, -0.15, 0.0, 0.15, 0.30)  # m, where along the lane the desired pose is at t = 0
OFFSETS_FIG9 = tuple(itertools.product((-0.12, 0.0, 0.12), (-0.12, 0.0, 0.12), (0.1,)))
LATENCIES_FIG9 = (0, 2, 3)  # a delayed loop overshoots: the one way past the waist's range short of the reach's end


def valid_start(sim: ps.PaperSimulation) -> bool:
    q0 = sim.q0[:3]
    if np.any(q0 <= ps.Q_MIN[:3]) or np.any(q0 >= ps.Q_MAX[:3]):
        return False
    s, _ = sim.measure(sim.q0, 0.0)
    return s is not None and 200.0 < s[0] < 800.0 and 200.0 < s[1] < 800.0


def simulation(scenario: ps.Scenario) -> ps.PaperSimulation | None:
    try:
        sim = ps.PaperSimulation(scenario)
    except ValueError:  # the desired pose or the start is out of reach
        return None
    return sim if valid_start(sim) else None


def left_region(summary: dict) -> bool:
    return summary["min_distance_to_fov_border_px"] < 0.0


def search_fig8() -> list:
    base = ps.SCENARIOS["fig8"]
    offsets = list(itertools.product(OFFSETS_XY, OFFSETS_XY, OFFSETS_Z))
    rows = []
    for latency in LATENCIES:
        pf_cache = {}
        for gain in BASELINE_GAINS:
            valid, bl_out, bl_lost, both = 0, 0, 0, []
            for off in offsets:
                sc = replace(base, initial_offset=off, latency_cycles=latency, baseline_gain=gain)
                sim = simulation(sc)
                if sim is None:
                    continue
                valid += 1
                bl = ps.summarize(sim.run("baseline"))
                if not left_region(bl):
                    continue
                bl_out += 1
                bl_lost += bl["lost_target_at_cycle"] is not None
                if off not in pf_cache:  # the improved method's run does not depend on the baseline's gain
                    pf_cache[off] = ps.summarize(sim.run("potential_field"))
                pf = pf_cache[off]
                if not left_region(pf) and pf["lost_target_at_cycle"] is None:
                    both.append((off, bl, pf))
            rows.append((latency, gain, valid, bl_out, bl_lost, both))
            print(
                f"| {latency} | {gain:g} | {valid} | {bl_out} | {bl_lost} | {len(both)} | {representative(both)} |",
                flush=True,
            )
    return rows


def search_fig9() -> list:
    base = ps.SCENARIOS["fig9"]
    rows = []
    for latency, y, z in itertools.product(LATENCIES_FIG9, LANES_Y, LANES_Z):
        valid, q1_out, q13_out, both, closest = 0, 0, 0, [], None
        for x, off in itertools.product(LANE_X, OFFSETS_FIG9):
            sc = replace(base, desired_start=(x, y, z), initial_offset=off, latency_cycles=latency)
            sim = simulation(sc)
            if sim is None:
                continue
            valid += 1
            m = ps.summarize(sim.run("baseline"))["min_joint_margin_rad"]
            q1_out += m[0] < 0
            past = min(-m[0], -m[2])  # > 0: both q1 and q3 past their ranges
            pf = None
            if past > 0:
                q13_out += 1
                pf = ps.summarize(sim.run("potential_field"))["min_joint_margin_rad"]
                if min(pf) > 0.0:
                    both.append(((x, *off), m, pf))
            if closest is None or past > closest[0]:
                closest = (past, (x, *off), m, pf)
        rows.append((latency, y, z, valid, q1_out, q13_out, both, closest))
        cl = "-"
        if closest is not None:
            cl = f"{np.round(closest[1], 3).tolist()}: baseline {np.round(closest[2], 2).tolist()}"
            if closest[3] is not None:
                cl += f", improved {np.round(closest[3], 2).tolist()}"
        print(f"| {latency} | {y:+.2f}, {z:+.2f} | {valid} | {q1_out} | {q13_out} | {len(both)} | {cl} |", flush=True)
    return rows


def representative(both: list) -> str:
    if not both:
        return "-"
    # The start whose baseline goes furthest outside M, the improved method's margin beside it.
    off, bl, pf = min(both, key=lambda c: c[1]["min_distance_to_fov_border_px"])
    return (
        f"offset {list(off)}: baseline {bl['min_distance_to_fov_border_px']:+.0f} px"
        f"{' lost at ' + str(bl['lost_target_at_cycle']) if bl['lost_target_at_cycle'] is not None else ''}, "
        f"improved {pf['min_distance_to_fov_border_px']:+.0f} px, converges in {pf['cycles_to_converge']}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("figure", choices=("fig8", "fig9"))
    args = ap.parse_args()
    t0 = time.monotonic()
    if args.figure == "fig8":
        print(f"starts: offsets x, y in {OFFSETS_XY} m, z in {OFFSETS_Z} m from the desired pose of SCENARIOS['fig8']")
        print(
            "| latency (cycles) | baseline gain (1/s) | valid starts | baseline leaves M | baseline loses the leaf "
            "| of those, improved keeps it in M | representative |"
        )
        print("|---|---|---|---|---|---|---|")
        search_fig8()
    else:
        print(f"lanes: x0 in {LANE_X} m, offsets {len(OFFSETS_FIG9)} (x, y in ±0.12 m, z +0.1 m), 36 cycles")
        print(
            "| latency (cycles) | lane y, z (m) | valid starts | baseline q1 past | baseline q1 and q3 past "
            "| of those, improved in range | closest (x0, dx, dy, dz): joint margins q1, q2, q3 (rad) |"
        )
        print("|---|---|---|---|---|---|---|")
        search_fig9()
    print(f"({time.monotonic() - t0:.0f} s)")


if __name__ == "__main__":
    main()
