"""The Foxglove layout of the live view (no rclpy): the 3D view of the arm over the row, both cameras (the hand
image with its overlay), the feature errors and the task state.

Written in the layout file format the Foxglove app imports and exports (Layouts -> Import from file):
`configById` (panel id "Type!name" -> that panel's config), `layout` (a split tree of panel ids),
`globalVariables`, `userNodes`, `playbackConfig`. Each panel's config is built with foxglove-sdk's own layout
types (`foxglove.layouts`, generated from the app's panel schemas), so its keys are the app's.

    scripts/run.sh python -m spray_live_view.layout            # rewrites layouts/spray_layout*.json
    scripts/run.sh python -m spray_live_view.layout --check    # exit 1 if a file differs from this code

Two files: `spray_layout.json` for the one-arm robot, `spray_layout_two_arms.json` for robot_two_arms.yaml (each
arm's hand camera with its overlay, its errors, joints and task state, labelled with the arm's name).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import foxglove.layouts as fl

from spray_core.robot import RobotGeometry
from spray_core.ros import topics

from . import streams

LAYOUTS = Path(__file__).resolve().parents[1] / "layouts"
LAYOUT_FILE = LAYOUTS / "spray_layout.json"  # the one-arm robot (spray_core/robot.yaml)
TWO_ARM_LAYOUT_FILE = LAYOUTS / "spray_layout_two_arms.json"
# each layout file and the shipped robot file whose arms it shows
LAYOUT_FILES = {LAYOUT_FILE: "robot.yaml", TWO_ARM_LAYOUT_FILE: "robot_two_arms.yaml"}

SCENE_JPEG = streams.SCENE.channel
# plot colours, each arm's series the next ones along
PALETTE = ("#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#46f0f0", "#f032e6", "#bcf60c", "#008080")


def _colors(arm: streams.ArmChannels, n: int) -> tuple[str, ...]:
    return tuple(PALETTE[(arm.index * n + i) % len(PALETTE)] for i in range(n))


def _config(model) -> dict:
    return json.loads(model.to_json())


def _visible(**extra) -> fl.BaseRendererBaseSettings:
    return fl.BaseRendererBaseSettings(visible=True, **extra)


def _series(path: str, label: str, color: str) -> fl.PlotSeries:
    return fl.PlotSeries(value=path, label=label, color=color, enabled=True, timestamp_method="headerStamp")


def _label(arm: streams.ArmChannels, text: str) -> str:
    return f"{arm.name}: {text}" if arm.name else text


def _hand_id(arm: streams.ArmChannels) -> str:
    return f"Image!hand_{arm.name}" if arm.name else "Image!hand"


def panel_configs(catalogue: streams.Catalogue = streams.ONE_ARM) -> dict[str, dict]:
    arms = catalogue.arms
    three_d_topics = {
        topics.ROBOT_DESCRIPTION: fl.BaseRendererUrdfTopicSettings(visible=True, control_mode="transforms"),
        topics.truth_topic("leaves"): _visible(),
    }
    for arm in arms:
        three_d_topics[arm.spray_markers] = _visible()
        three_d_topics[arm.arm_topics.PATH] = fl.BaseRendererPosesTopicSettings(
            visible=True, type="line", line_width=0.004
        )
        three_d_topics[arm.hand.channel] = _visible()
    three_d = fl.ThreeDeeConfig(
        follow_tf=topics.BASE_LINK,
        fixed_frame=topics.ODOM,
        follow_mode="follow-position",
        camera_state=fl.ThreeDeeCameraState(
            distance=1.6, perspective=True, phi=55.0, theta_offset=-60.0, target=(0.0, -0.4, 0.0), fovy=45.0
        ),
        topics=three_d_topics,
    )
    hands = {
        _hand_id(arm): fl.ImageConfig(
            image_mode=fl.ImageModeConfig(
                image_topic=arm.hand.channel,
                calibration_topic=arm.arm_topics.HAND_INFO,
                annotations={arm.hand_overlay: fl.ImageAnnotationSettings(visible=True)},
            ),
            synchronize=False,  # the overlay of a frame may come a moment after it
        )
        for arm in arms
    }
    scene = fl.ImageConfig(
        image_mode=fl.ImageModeConfig(image_topic=SCENE_JPEG, calibration_topic=topics.SCENE_INFO),
        topics={topics.truth_topic("leaves"): _visible()},  # projected through /tf when it is there
        synchronize=False,
    )
    errors = fl.PlotConfig(
        paths=[
            _series(f"{arm.feature_error}.vector.{axis}", _label(arm, text), color)
            for arm in arms
            for axis, text, color in zip(
                "xyz", ("xg - u* (px)", "yg - v* (px)", "s3 - s3* (px)"), _colors(arm, 3), strict=True
            )
        ],
        show_legend=True,
        legend_display="floating",
        x_axis_val="timestamp",
        y_axis_label="feature error s - s* (px)",
    )
    joints = fl.PlotConfig(
        paths=[
            _series(f"{arm.arm_topics.JOINT_STATES}.position[{i}]", _label(arm, f"q{i + 1} (rad)"), color)
            for arm in arms
            for i, color in enumerate(_colors(arm, 4))
        ],
        show_legend=True,
        legend_display="floating",
        x_axis_val="timestamp",
    )
    task = fl.StateTransitionsConfig(
        paths=[
            fl.StateTransitionsSeries(
                value=f"{arm.arm_topics.TASK_STATE}.state",
                label=_label(arm, "spray task"),
                timestamp_method="headerStamp",
            )
            for arm in arms
        ],
    )
    return {
        "3D!spray": _config(three_d),
        **{pid: _config(cfg) for pid, cfg in hands.items()},
        "Image!scene": _config(scene),
        "Plot!feature_error": _config(errors),
        "Plot!joints": _config(joints),
        "StateTransitions!task": _config(task),
    }


def _row(ids: list[str]):
    """A row of panels of equal widths (a split tree)."""
    if len(ids) == 1:
        return ids[0]
    return {"direction": "row", "first": ids[0], "second": _row(ids[1:]), "splitPercentage": 100.0 / len(ids)}


def layout(arm_names=("",)) -> dict:
    catalogue = streams.Catalogue.of(arm_names)
    configs = panel_configs(catalogue)
    configs["3D!spray"]["title"] = "arm over the row" if len(catalogue.arms) == 1 else "arms over the row"
    hands = [_hand_id(arm) for arm in catalogue.arms]
    cameras = (
        {"direction": "row", "first": hands[0], "second": "Image!scene", "splitPercentage": 45}
        if len(hands) == 1
        else {"direction": "row", "first": _row(hands), "second": "Image!scene", "splitPercentage": 62}
    )
    tree = {
        "direction": "row",
        "first": "3D!spray",
        "second": {
            "direction": "column",
            "first": cameras,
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


def render(arm_names=("",)) -> str:
    return json.dumps(layout(arm_names), indent=2, sort_keys=True) + "\n"


def read_topics(doc: dict) -> set[str]:
    """Every topic the panels of a layout document read."""
    found = set()
    for cfg in doc["configById"].values():
        found |= set(cfg.get("topics", {}))
        mode = cfg.get("imageMode", {})
        found |= {mode[k] for k in ("imageTopic", "calibrationTopic") if k in mode}
        found |= set(mode.get("annotations", {}))
        found |= {series["value"].split(".")[0] for series in cfg.get("paths", [])}
    return found


def panel_ids(tree) -> list[str]:
    """The panel ids of a layout split tree, left to right."""
    if isinstance(tree, str):
        return [tree]
    return panel_ids(tree["first"]) + panel_ids(tree["second"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only compare the files with this code")
    args = ap.parse_args(argv)
    stale = 0
    for path, robot in LAYOUT_FILES.items():
        text = render(RobotGeometry.load(robot).arm_names)
        if args.check:
            same = path.is_file() and path.read_text() == text
            stale += not same
            print(f"{path}: {'up to date' if same else 'differs from spray_live_view.layout'}")
        else:
            path.write_text(text)
            print(f"wrote {path}")
    return 1 if stale else 0


if __name__ == "__main__":
    sys.exit(main())
