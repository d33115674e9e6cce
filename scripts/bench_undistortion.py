#!/usr/bin/env python3
"""Undistortion benchmark: the two ways to compute the paper's moment features on the ideal pinhole geometry of a
distorting camera, their cost per frame and their error against the simulator's exact features.

  image:  rectify the whole image (spray_core.lens.Rectifier: cv2.remap with maps made once per camera_info), then
          segment and take the moments of the mask, as the nodes do;
  points: segment the raw image, take the blob's outer contour (half a pixel outward, crop_detection.blob_outline),
          undistort its points (cv2.undistortPoints, iterated) and take the polygon's moments (Green's theorem).

Frames: the simulator's hand camera (640x480) with a wide-angle plumb_bob lens, leaves passing under the arm at
its initial pose; the scene camera's (1296x966) remap cost as well. Prints the medians and the worst errors; the
minimum cost is the figure of an idle machine (the medians grow with the load of a shared one).

    scripts/run.sh python scripts/bench_undistortion.py [--frames 40] [--threads 2]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from spray_core.camera import PinholeCamera
from spray_core.lens import LensModel, Rectifier
from spray_core.moments import features_from_mask, features_from_moments, polygon_moments
from spray_perception.crop_detection import blob_outline
from spray_perception.segmentation import SegmentationConfig, segment
from spray_sim import scenario, simulation

LENS = [-0.28, 0.09, 0.0012, -0.0008, -0.012]  # a wide-angle USB camera (tests/unit/test_lens.py)


def frames(count: int):
    over = {
        "row": {"num_leaves": 4, "first_leaf_x": 0.30, "spacing": [0.12, 0.16]},
        "platform": {"jolts": {"enabled": False}, "speed_profile": {"type": "constant", "speed": 0.15}},
        "cameras": {"hand": {"distortion": LENS}},
    }
    sc = scenario.load_scenario(None, seed=3, overrides=over)
    sim = simulation.Simulation(sc, simulation.SimConfig(publish_scene_camera=False))
    out = []
    while sim.t < 6.0 and len(out) < count:
        _, events = sim.advance()
        if "hand" not in events:
            continue
        truth = sim.hand_features_truth()
        if len(truth) == 1 and truth[0].fully_visible:
            out.append((sim.render("hand"), truth[0].features))
    return out, sc.hand.lens


def error(f, t) -> tuple[float, float]:
    return float(np.hypot(f.xg - t.xg, f.yg - t.yg)), abs(f.size / t.size - 1.0)


def timed(fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    return out, (time.perf_counter() - t0) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--threads", type=int, default=2, help="cv2.setNumThreads (the nodes' machine: 2 cores)")
    args = ap.parse_args()
    cv2.setNumThreads(args.threads)
    data, lens = frames(args.frames)
    seg_cfg = SegmentationConfig()
    _, t_maps = timed(Rectifier, lens)
    rect = Rectifier(lens)
    rows = {"image": [], "points": [], "none": []}
    cost = {"remap": [], "image": [], "points extra": [], "segment": []}
    for img, truth in data:
        rectified, ms = timed(rect.rectify, img)
        cost["remap"].append(ms)
        seg, ms_seg = timed(segment, rectified, seg_cfg)
        cost["image"].append(ms + ms_seg)
        if not seg.blobs:
            continue
        blob = max(seg.blobs, key=lambda b: b.area)
        rows["image"].append(error(features_from_mask(seg.labels == blob.label), truth))
        raw_seg, ms_seg = timed(segment, img, seg_cfg)
        cost["segment"].append(ms_seg)
        raw_blob = max(raw_seg.blobs, key=lambda b: b.area)
        rows["none"].append(error(features_from_mask(raw_seg.labels == raw_blob.label), truth))
        t0 = time.perf_counter()
        outline = blob_outline(img, raw_seg, raw_blob, seg_cfg, False)
        feats = features_from_moments(polygon_moments(lens.undistort(outline)))
        cost["points extra"].append((time.perf_counter() - t0) * 1e3)
        rows["points"].append(error(feats, truth))
    print(f"hand camera 640x480, plumb_bob D={LENS}, {len(rows['image'])} frames, cv2 threads {args.threads}")
    print(f"  maps (initUndistortRectifyMap, once per camera_info): {t_maps:.1f} ms")
    for name, label in (("remap", "image : remap"), ("points extra", "points: contour + undistortPoints + moments")):
        print(f"  {label}: {np.median(cost[name]):.2f} ms median, {np.min(cost[name]):.2f} ms min")
    seg_ms = cost["segment"]
    print(f"  (segmentation of the frame: {np.median(seg_ms):.2f} ms median, {np.min(seg_ms):.2f} min, both ways)")
    for name, errs in rows.items():
        e = np.asarray(errs)
        label = {"image": "image (remap)", "points": "points", "none": "no correction"}[name]
        print(
            f"  {label:14s}: centroid error median {np.median(e[:, 0]):.2f} px, max {e[:, 0].max():.2f} px; "
            f"size error median {np.median(e[:, 1]):.2%}, max {e[:, 1].max():.2%}"
        )
    scene = PinholeCamera(1296, 966, 1100.0, 1100.0, 647.5, 482.5)
    srect = Rectifier(LensModel(scene, "plumb_bob", (-0.2, 0.05, 0.0, 0.0, 0.0)))
    simg = np.random.default_rng(0).integers(0, 255, (966, 1296, 3), np.uint8)
    ms = [timed(srect.rectify, simg)[1] for _ in range(30)]
    print(f"scene camera 1296x966: remap {np.median(ms):.2f} ms median, {np.min(ms):.2f} ms min")


if __name__ == "__main__":
    main()
