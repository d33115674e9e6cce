#!/usr/bin/env python3
"""Perception benchmark: time per frame of the moment extractor (640x480) and the scene localizer (1296x966),
median and p99, on rendered frames, each with two variants in the same run and their ratio.

* moment extraction: segmentation of the full frame every time vs. segmentation of an ROI around the last
  target (the node's default, tracking.use_roi), target <= 3 ms; and the full frame's segmentation alone at
  full vs. half resolution (what the frames without a tracked leaf cost, and a coarse pass would);
* scene localization: segmentation at full resolution vs. at half resolution with each blob's outline
  re-segmented at full resolution in its bounding box (the node's default), target <= 15 ms.

Frames: the eye-in-hand sequence is rendered with spray_perception.synthetic (a camera moving over leaves, so
the target is in view in every frame); the scene sequence with the simulator's renderer (spray_sim) when it is
importable, else with spray_perception.synthetic. Rendering is not timed. The accuracy of each variant against
the truth is printed too, so a speed-up that costs accuracy shows.

    scripts/run.sh python scripts/bench_perception.py [--hand-frames 300] [--scene-frames 60]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from spray_core import transforms as tf
from spray_core.features import STATUS_OK
from spray_core.moments import features_from_moments
from spray_core.scene import Leaf, leaf_outline, projected_moments
from spray_perception import synthetic as syn
from spray_perception.blob_tracking import TargetTracker
from spray_perception.crop_localization import CropLocalizer, CropTrackerConfig
from spray_perception.platform_velocity import VelocityFitConfig
from spray_perception.segmentation import SegmentationConfig, segment


def stats_ms(samples) -> tuple[float, float]:
    a = np.asarray(samples) * 1e3
    return float(np.median(a)), float(np.percentile(a, 99))


def hand_frames(n: int, seed: int = 0):
    """Camera 0.30 m above a row of leaves, moving 3 mm per frame along the row, with noise and blur."""
    rng = np.random.default_rng(seed)
    cam = syn.hand_camera()
    leaves = [
        Leaf(
            leaf_outline(rng.uniform(0.03, 0.06), rng),
            np.array([x, rng.uniform(-0.02, 0.02), 0.0]),
            yaw=rng.uniform(0, 2 * np.pi),
            roll=rng.uniform(-0.17, 0.17),
        )
        for x in np.arange(0.0, 0.003 * n + 0.4, 0.12)
    ]
    frames = []
    for k in range(n):
        pose = syn.down_looking_pose(0.003 * k, 0.0, 0.30)
        frames.append((syn.render_rgb(cam, pose, leaves, rng, noise_sigma=4.0, blur_sigma=0.8), pose))
    return cam, leaves, frames


def bench_hand(n: int) -> None:
    cam, leaves, frames = hand_frames(n)
    print(f"\n== moment extraction, {cam.width}x{cam.height}, {n} frames (synthetic renderer, noise 4, blur 0.8 px)")
    results = {}
    for name, use_roi in (("full frame", False), ("ROI around last target", True)):
        tracker = TargetTracker(use_roi=use_roi)
        times, errs, rois = [], [], 0
        for img, pose in frames:
            t0 = time.perf_counter()
            r = tracker.process(img)
            times.append(time.perf_counter() - t0)
            rois += r.used_roi
            if r.status == STATUS_OK:
                truth = [
                    features_from_moments(projected_moments(cam, pose, lf.world_polygon()))
                    for lf in leaves
                    if _in_view(cam, pose, lf)
                ]
                if truth:
                    e = min(np.hypot(r.features.xg - t.xg, r.features.yg - t.yg) for t in truth)
                    errs.append(e)
        med, p99 = stats_ms(times)
        results[name] = med
        err = f"max centroid error {max(errs):.3f} px over {len(errs)} OK frames" if errs else "no OK frame"
        print(f"  {name:<26} median {med:6.2f} ms   p99 {p99:6.2f} ms   ({rois} ROI frames; {err})")
    ratio = results["full frame"] / results["ROI around last target"]
    print(f"  speed-up ROI vs full frame: x{ratio:.2f}   (target <= 3 ms per frame)")
    # Without a tracked leaf (pre-positioning: most frames of a spray run) the node segments the whole frame.
    # What a coarse-to-fine acquisition would start from: the segmentation alone at full and at half resolution,
    # alternated frame by frame (not used by the node).
    seg_times = {1: [], 2: []}
    configs = {scale: SegmentationConfig(scale=scale) for scale in seg_times}
    for img, _ in frames:
        for scale, cfg in configs.items():
            t0 = time.perf_counter()
            segment(img, cfg)
            seg_times[scale].append(time.perf_counter() - t0)
    (full_med, _), (half_med, _) = stats_ms(seg_times[1]), stats_ms(seg_times[2])
    print(
        f"  full-frame segmentation alone: median {full_med:.2f} ms at full resolution, {half_med:.2f} ms at half "
        f"resolution (x{half_med / full_med:.2f})"
    )


def _in_view(cam, pose, leaf) -> bool:
    try:
        px = tf.apply(tf.invert(pose), leaf.world_polygon())
        return bool(np.all(cam.contains(cam.project(px))))
    except ValueError:
        return False


def scene_frames(n: int):
    """(camera, base_from_camera, canopy height, [(image, stamp, truth positions in base_link)], source)."""
    try:
        from spray_sim.scenario import load_scenario
        from spray_sim.simulation import SimConfig, Simulation
    except ImportError:
        load_scenario = None
    if load_scenario is not None:
        h = 0.125
        sc = load_scenario(
            None,
            seed=1,
            overrides={
                "row": {"canopy_height": [h, h]},
                "platform": {
                    "jolts": {"enabled": False},
                    "speed_profile": {"type": "constant", "speed": 0.25},
                },
            },
        )
        sim = Simulation(sc, SimConfig(render_hand=False))
        frames = []
        while len(frames) < n:
            _, events = sim.advance()
            if "scene" in events and round(sim.t * 10) % 2 == 0:  # every other frame
                base_from_world = tf.invert(sim.world_from_base())
                truth = np.array([tf.apply(base_from_world, lf.leaf.position) for lf in sim.leaves])
                frames.append((sim.render("scene"), sim.t, truth, np.array([lf.diameter for lf in sim.leaves])))
        return (
            sc.scene.camera,
            sc.scene.base_from_camera,
            h,
            frames,
            "spray_sim renderer, default scenario (noise, blur, leaf tilt) without jolts, at 0.25 m/s",
        )
    cam = syn.scene_camera()
    T = syn.scene_camera_extrinsics(0.7, 0.05, np.deg2rad(45))
    rng = np.random.default_rng(2)
    h = 0.1
    leaves = [
        Leaf(leaf_outline(rng.uniform(0.03, 0.06), rng), np.array([x, rng.uniform(-0.03, 0.03), h]))
        for x in np.arange(0.5, 0.5 + 0.015 * n + 1.5, 0.5)
    ]
    frames = []
    for k in range(n):
        x = 0.015 * k
        img = syn.render_rgb(cam, tf.make_transform(None, (x, 0, 0)) @ T, leaves, rng, noise_sigma=4.0)
        frames.append(
            (
                img,
                k * 0.1,
                np.array([lf.position - [x, 0, 0] for lf in leaves]),
                np.array([lf.diameter for lf in leaves]),
            )
        )
    return cam, T, h, frames, "synthetic renderer, noise 4"


def bench_scene(n: int) -> None:
    cam, T, h, frames, source = scene_frames(n)
    print(f"\n== scene localization, {cam.width}x{cam.height}, {n} frames ({source})")
    variants = (
        ("full resolution", SegmentationConfig(scale=1, min_area=80.0), True, True),
        ("1/2 res + full-res outlines", SegmentationConfig(scale=2, min_area=80.0), True, True),
        ("1/2 res, no refinement", SegmentationConfig(scale=2, min_area=80.0), False, True),
        ("1/2 res + outlines, no ground odometry", SegmentationConfig(scale=2, min_area=80.0), True, False),
    )
    results = {}
    for name, seg, refine, ground in variants:
        loc = CropLocalizer(
            cam,
            T,
            h,
            seg,
            CropTrackerConfig(velocity=VelocityFitConfig(from_ground=ground)),
            refine_full_resolution=refine,
        )
        times, errs, derrs = [], [], []
        for img, stamp, truth, diameters in frames:
            t0 = time.perf_counter()
            res = loc.process(img, stamp)
            times.append(time.perf_counter() - t0)
            for d in res.detections:
                dist = np.linalg.norm(truth - d.position, axis=1)
                errs.append(float(np.min(dist)))
                derrs.append(abs(d.diameter / diameters[int(np.argmin(dist))] - 1.0))
        med, p99 = stats_ms(times)
        results[name] = med
        v = res.velocity.velocity
        err = (
            f"{len(errs)} detections: max position error {max(errs) * 1e3:.2f} mm, median diameter error "
            f"{np.median(derrs) * 100:.1f} %"
            if errs
            else "no detection"
        )
        print(f"  {name:<38} median {med:6.2f} ms   p99 {p99:6.2f} ms   ({err}; v = {v[0]:.4f} m/s)")
    ratio = results["full resolution"] / results["1/2 res + full-res outlines"]
    print(f"  speed-up 1/2 res + full-res outlines vs full resolution: x{ratio:.2f}   (target <= 15 ms per frame)")
    extra = results["1/2 res + full-res outlines"] / results["1/2 res + outlines, no ground odometry"]
    print(f"  cost of the ground odometry (parallax heights, metric speed): x{extra:.2f} of the frame time")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--hand-frames", type=int, default=300)
    ap.add_argument("--scene-frames", type=int, default=60)
    args = ap.parse_args()
    print(f"OpenCV {cv2.__version__}, {cv2.getNumThreads()} threads; numpy {np.__version__}")
    bench_hand(args.hand_frames)
    bench_scene(args.scene_frames)


if __name__ == "__main__":
    main()
