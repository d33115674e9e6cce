#!/usr/bin/env python3
"""Image codec benchmark for the recorder (spray_core/ros/compressed_image.py) on real frames from a bag with raw
images (a spray run recorded with `--set "record_options.images=[--image-format, raw]"`, or any older run):

* per camera: encode time per frame (median, p95) and size per frame for PNG (level 3) and JPEG (quality 90 and
  95), and the ratio PNG / JPEG of both;
* for the hand camera: the features the moment extractor's core (TargetTracker, the shipped configuration)
  computes from each decoded JPEG frame against the ones from the raw frame: status agreement, and the largest
  and the median difference of centroid (px), area (relative) and orientation (rad). PNG is lossless: the
  features are identical (checked here too).

    scripts/run.sh python scripts/bench_image_codec.py --bag out/runs/<run>/bag [--frames 120]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from spray_bag.reader import Bag
from spray_core.ros.compressed_image import compress_image, decompress_image
from spray_core.ros.conversions import image_to_array, parse_image_cdr
from spray_eval.configuration import resolve

CAMERAS = {"hand": "/hand_camera/image_raw", "scene": "/scene_camera/image_raw"}
VARIANTS = (("png", {"codec": "png", "png_level": 3}), ("jpeg90", {"codec": "jpeg", "jpeg_quality": 90}),
            ("jpeg95", {"codec": "jpeg", "jpeg_quality": 95}))  # fmt: skip


def frames(bag: Bag, topic: str, n: int) -> list:
    """n raw frames spread over the bag (every k-th)."""
    total = bag.topics[topic].message_count
    step = max(1, total // n)
    out = []
    for i, msg in enumerate(bag.messages([topic])):
        if i % step == 0:
            out.append(parse_image_cdr(msg.data))
        if len(out) >= n:
            break
    return out


def encode_stats(images: list, params: dict) -> tuple[np.ndarray, np.ndarray, list]:
    times, sizes, decoded = [], [], []
    for img in images:
        t0 = time.perf_counter()
        packed = compress_image(img, **params)
        times.append(time.perf_counter() - t0)
        sizes.append(len(packed.data))
        decoded.append(image_to_array(decompress_image(packed)))
    return np.array(times), np.array(sizes), decoded


def tracker_factory():
    """The moment extractor's core with the shipped configuration (the graph's own values)."""
    return resolve().moment_extractor.tracker


def feature_diffs(raw_frames: list, decoded: list, make_tracker) -> dict:
    """Run one tracker over the raw sequence and one over the decoded one (trackers keep state)."""
    t_raw, t_dec = make_tracker(), make_tracker()
    same_status, centroid, area, orient = 0, [], [], []
    for raw, dec in zip(raw_frames, decoded, strict=True):
        a, b = t_raw.process(raw), t_dec.process(dec)
        same_status += a.status == b.status
        if a.features is not None and b.features is not None:
            fa, fb = a.features, b.features
            centroid.append(float(np.hypot(fa.xg - fb.xg, fa.yg - fb.yg)))
            area.append(abs(fa.area - fb.area) / max(fa.area, 1e-9))
            orient.append(abs((fa.orientation - fb.orientation + np.pi / 2) % np.pi - np.pi / 2))
    return {"frames": len(raw_frames), "same_status": same_status, "with_target": len(centroid),
            "centroid_px": centroid, "area_rel": area, "orientation_rad": orient}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bag", required=True, help="bag with raw sensor_msgs/Image camera topics")
    ap.add_argument("--frames", type=int, default=120, help="frames per camera (spread over the bag)")
    args = ap.parse_args()
    bag = Bag(args.bag)
    make_tracker = tracker_factory()
    for camera, topic in CAMERAS.items():
        if topic not in bag.topics:
            print(f"{topic}: not in the bag (raw images needed)")
            continue
        images = frames(bag, topic, args.frames)
        raw_bytes = images[0].step * images[0].height
        print(f"\n== {camera} camera {images[0].width}x{images[0].height} {images[0].encoding}, {len(images)} frames")
        results = {}
        for name, params in VARIANTS:
            times, sizes, decoded = encode_stats(images, params)
            results[name] = (times, sizes, decoded)
            med, p95 = np.median(times) * 1e3, np.percentile(times, 95) * 1e3
            print(f"  {name:7s} encode median {med:6.2f} ms  p95 {p95:6.2f} ms"
                  f"  size {sizes.mean() / 1e3:7.1f} kB ({sizes.mean() / raw_bytes * 100:4.1f} % of raw)")  # fmt: skip
        png_t, png_s, _ = results["png"]
        for name in ("jpeg90", "jpeg95"):
            t, s, _ = results[name]
            ratio_t, ratio_s = np.median(png_t) / np.median(t), png_s.mean() / s.mean()
            print(f"  png / {name}: encode time x{ratio_t:.1f}, size x{ratio_s:.1f}")
        if camera != "hand":
            continue
        raw_pixels = [image_to_array(img, copy=True) for img in images]
        lossless = all(np.array_equal(a, b) for a, b in zip(raw_pixels, results["png"][2], strict=True))
        print(f"  png decoded == raw pixels in every frame: {lossless}")
        for name in ("png", "jpeg90", "jpeg95"):
            d = feature_diffs(raw_pixels, results[name][2], make_tracker)
            line = f"  features {name:7s}: same status {d['same_status']}/{d['frames']}, with target {d['with_target']}"
            if d["with_target"]:
                c, a, o = (np.array(d[k]) for k in ("centroid_px", "area_rel", "orientation_rad"))
                line += (f"; centroid max {c.max():.3f} px median {np.median(c):.3f};"
                         f" area max {a.max() * 100:.2f} % median {np.median(a) * 100:.2f} %;"
                         f" orientation max {o.max():.4f} rad")  # fmt: skip
            print(line)
    bag.close()


if __name__ == "__main__":
    main()
