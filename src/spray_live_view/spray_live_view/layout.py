"""The Foxglove layout of the live view (no rclpy): the 3D view of the arm over the row, both cameras (the hand
image with its overlay), the feature errors and the task state.

Written in the layout file format the Foxglove app imports and exports (Layouts -> Import from file):
`configById` (panel id "Type!name" -> that panel's config), `layout` (a split tree of panel ids),
`globalVariables`, `userNodes`, `playbackConfig`. Each panel's config is built with foxglove-sdk's own layout
types (`foxglove.layouts`, generated from the app's panel schemas), so its keys are the app's.

    scripts/run.sh python -m spray_live_view.layout            # rewrites layouts/spray_layout.json
    scripts/run.sh python -m spray_live_view.layout --check    # exit 1 if the file differs from this code
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import foxglove.layouts as fl

from spray_core.ros import topics

from . import streams

LAYOUT_FILE = Path(__file__).resolve().parents[1] / "layouts" / "spray_layout.json"

HAND_JPEG = topics.ROOT.HAND_IMAGE + "/compressed"
SCENE_JPEG = topics.SCENE_IMAGE + "/compressed"


def _config(model) -> dict:
    return json.loads(model.to_json())


def _visible(**extra) -> fl.BaseRendererBaseSettings:
    return fl.BaseRendererBaseSettings(visible=True, **extra)


def _series(path: str, label: str, color: str) -> fl.PlotSeries:
    return fl.PlotSeries(value=path, label=label, color=color, enabled=True, timestamp_method="headerStamp")


def panel_configs() -> dict[str, dict]:
    three_d = fl.ThreeDeeConfig(
        follow_tf=topics.BASE_LINK,
        fixed_frame=topics.ODOM,
        follow_mode="follow-position",
        camera_state=fl.ThreeDeeCameraState(
            distance=1.6, perspective=True, phi=55.0, theta_offset=-60.0, target=(0.0, -0.4, 0.0), fovy=45.0
        ),
        topics={
            topics.ROBOT_DESCRIPTION: fl.BaseRendererUrdfTopicSettings(visible=True, control_mode="transforms"),
            topics.truth_topic("leaves"): _visible(),
            streams.SPRAY_MARKERS: _visible(),
            topics.ROOT.PATH: fl.BaseRendererPosesTopicSettings(visible=True, type="line", line_width=0.004),
            HAND_JPEG: _visible(),
        },
    )
    hand = fl.ImageConfig(
        image_mode=fl.ImageModeConfig(
            image_topic=HAND_JPEG,
            calibration_topic=topics.ROOT.HAND_INFO,
            annotations={streams.HAND_OVERLAY: fl.ImageAnnotationSettings(visible=True)},
        ),
        synchronize=False,  # the overlay of a frame may come a moment after it
    )
    scene = fl.ImageConfig(
        image_mode=fl.ImageModeConfig(image_topic=SCENE_JPEG, calibration_topic=topics.SCENE_INFO),
        topics={topics.truth_topic("leaves"): _visible()},  # projected through /tf when it is there
        synchronize=False,
    )
    err = streams.FEATURE_ERROR
    errors = fl.PlotConfig(
        paths=[
            _series(f"{err}.vector.x", "xg - u* (px)", "#e6194b"),
            _series(f"{err}.vector.y", "yg - v* (px)", "#3cb44b"),
            _series(f"{err}.vector.z", "s3 - s3* (px)", "#4363d8"),
        ],
        show_legend=True,
        legend_display="floating",
        x_axis_val="timestamp",
        y_axis_label="feature error s - s* (px)",
    )
    joints = fl.PlotConfig(
        paths=[
            _series(f"{topics.ROOT.JOINT_STATES}.position[{i}]", name, color)
            for i, (name, color) in enumerate(
                [("q1 (rad)", "#e6194b"), ("q2 (rad)", "#3cb44b"), ("q3 (rad)", "#4363d8"), ("q4 (rad)", "#f58231")]
            )
        ],
        show_legend=True,
        legend_display="floating",
        x_axis_val="timestamp",
    )
    task = fl.StateTransitionsConfig(
        paths=[
            fl.StateTransitionsSeries(
                value=f"{topics.ROOT.TASK_STATE}.state", label="spray task", timestamp_method="headerStamp"
            )
        ],
    )
    return {
        "3D!spray": _config(three_d),
        "Image!hand": _config(hand),
        "Image!scene": _config(scene),
        "Plot!feature_error": _config(errors),
        "Plot!joints": _config(joints),
        "StateTransitions!task": _config(task),
    }


def layout() -> dict:
    configs = panel_configs()
    configs["3D!spray"]["title"] = "arm over the row"
    tree = {
        "direction": "row",
        "first": "3D!spray",
        "second": {
            "direction": "column",
            "first": {"direction": "row", "first": "Image!hand", "second": "Image!scene", "splitPercentage": 45},
            "second": {
                "direction": "row",
                "first": "Plot!feature_error",
                "second": {"direction": "column", "first": "StateTransitions!task", "second": "Plot!joints"},
                "splitPercentage": 55,
            },
            "splitPercentage": 55,
        },
        "splitPercentage": 42,
    }
    return {
        "configById": configs,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": tree,
    }


def render() -> str:
    return json.dumps(layout(), indent=2, sort_keys=True) + "\n"


def panel_ids(tree) -> list[str]:
    """The panel ids of a layout split tree, left to right."""
    if isinstance(tree, str):
        return [tree]
    return panel_ids(tree["first"]) + panel_ids(tree["second"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only compare the file with this code")
    ap.add_argument("--out", type=Path, default=LAYOUT_FILE)
    args = ap.parse_args(argv)
    text = render()
    if args.check:
        same = args.out.is_file() and args.out.read_text() == text
        print(f"{args.out}: {'up to date' if same else 'differs from spray_live_view.layout'}")
        return 0 if same else 1
    args.out.write_text(text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
