"""The teach-in of s* (spray_planner/teach.py): the taught file, the rule that turns it into the planner's spray
pose, checked against the projection of real leaf outlines (spray_core.scene), the teleop's keys, and the teach
teleop's parameter file."""

import time

import numpy as np
import pytest
import yaml

from spray_core import transforms as tf
from spray_core.arm_model import NOZZLE_IN_CAMERA, ArmModel
from spray_core.camera import PinholeCamera
from spray_core.config import describe, from_values, params_file_values
from spray_core.errors import InvalidInputError
from spray_core.moments import features_from_moments
from spray_core.robot import RobotGeometry
from spray_core.scene import leaf_outline, projected_moments
from spray_planner.arm_bridge import ArmOnRobot
from spray_planner.config import TeachConfig
from spray_planner.potential_field import PotentialFieldParams
from spray_planner.spray_task import SprayTask, TaskConfig
from spray_planner.targeting import COMPUTED_POSE, HEIGHT_FACTOR, SprayPose, Targeting, desired_features
from spray_planner.teach import (
    JOG_KEYS,
    Jog,
    KeyReader,
    TaughtSStar,
    load_taught,
    parse_key,
    save_taught,
    spray_pose_from_file,
    taught_nozzle_height_from_truth,
    teach_from_samples,
)

CAMERA = PinholeCamera(640, 480, 566.0, 566.0, 319.5, 239.5)
# optical frame looking straight down: x along world x, y along world -y, z along world -z
DOWN = np.diag([1.0, -1.0, -1.0])


def seen_at_spray_pose(camera, diameter, nozzle_xy, height, seed):
    """(u, v, s3, enclosing px) of a level leaf (a real outline) with the nozzle `height` above its centroid and
    `nozzle_xy` (m, optical frame) from the camera: the exact projection, no formula of teach.py."""
    outline = leaf_outline(diameter, np.random.default_rng(seed))
    polygon = np.hstack([outline, np.zeros((len(outline), 1))])  # centroid at the world origin
    centroid_in_camera = np.array([nozzle_xy[0], nozzle_xy[1], height])  # the camera level with the nozzle
    world_from_camera = tf.make_transform(DOWN, -DOWN @ centroid_in_camera)
    f = features_from_moments(projected_moments(camera, world_from_camera, polygon))
    px = camera.project(tf.apply(tf.invert(world_from_camera), polygon))
    enclosing = 2.0 * np.max(np.linalg.norm(px - [f.xg, f.yg], axis=1))
    return np.array([f.xg, f.yg, f.size, enclosing])


def test_a_file_taught_at_the_computed_s_star_reproduces_it_for_every_leaf(tmp_path):
    d_taught, ratio = 0.045, 0.72
    s = desired_features(CAMERA, d_taught, ratio)  # what the camera sees at today's spray pose
    enclosing = CAMERA.fx / HEIGHT_FACTOR  # the leaf's diameter imaged at 2.8 d
    taught = teach_from_samples([[*s, enclosing]] * 3, CAMERA, HEIGHT_FACTOR * d_taught, "typed")
    path = save_taught(tmp_path / "taught.yaml", taught)
    pose = spray_pose_from_file(str(path))
    assert pose.height_factor == pytest.approx(HEIGHT_FACTOR, rel=1e-12)
    assert np.allclose(pose.nozzle_xy, NOZZLE_IN_CAMERA[:2], rtol=1e-12, atol=0)
    for d, r in [(0.03, 0.6), (0.045, 0.72), (0.06, 0.8), (0.1, 0.5)]:
        assert np.allclose(desired_features(CAMERA, d, r, pose), desired_features(CAMERA, d, r), rtol=1e-12, atol=0)
    # ... and so in the task's targeting, frame by frame
    cfg = TaskConfig()
    a, b = Targeting(cfg, CAMERA, pose), Targeting(cfg, CAMERA)
    for i in range(10):
        feats = np.array([300.0 + i, 200.0, 140.0 + i])
        sa = a.s_star(feats, 190.0 + i, 0.05, 0.14)
        sb = b.s_star(feats, 190.0 + i, 0.05, 0.14)
        assert np.allclose(sa, sb, rtol=1e-12, atol=0)


@pytest.mark.parametrize(
    "live", [CAMERA, PinholeCamera(1280, 960, 1131.0, 1133.0, 641.2, 478.9)], ids=["same_K", "new_K"]
)
def test_the_taught_pose_gives_what_the_camera_sees_of_another_leaf_at_it(live):
    """Teach with a nozzle offset and height the URDF and the paper do not have (a real robot's): the planner's s*
    for another leaf, of another size and shape, is what the camera sees with the nozzle over that leaf's
    centroid at the taught height ratio, also with another camera (a new calibration's K)."""
    nozzle, k = (-0.025, -0.004), 2.4
    d1, d2 = 0.05, 0.032
    seen1 = seen_at_spray_pose(CAMERA, d1, nozzle, k * d1, seed=3)
    taught = teach_from_samples([seen1], CAMERA, k * d1, "typed")
    assert taught.diameter == pytest.approx(d1, rel=1e-9)  # d from the image and the height
    pose = taught.pose()
    assert pose.height_factor == pytest.approx(k, rel=1e-9)
    assert np.allclose(pose.nozzle_xy, nozzle, atol=1e-12)
    seen2 = seen_at_spray_pose(live, d2, nozzle, k * d2, seed=8)
    ratio2 = seen2[2] / seen2[3]  # the leaf's own, measured shape ratio
    assert np.allclose(desired_features(live, d2, ratio2, pose), seen2[:3], atol=1e-6)
    # not what today's computed s* asks for
    assert np.max(np.abs(desired_features(live, d2, ratio2) - seen2[:3])) > 10.0


def test_the_task_takes_the_taught_height_for_its_window_and_approach():
    robot_arm = ArmOnRobot(ArmModel(), RobotGeometry.load().base_from_arm)
    pf = PotentialFieldParams(visual_period=1 / 30, dof=3)
    pose = SprayPose((-0.02, -0.01), 2.2)
    task = SprayTask(TaskConfig(), robot_arm, CAMERA, pf, tool_yaw=0.97, pose=pose)
    assert task.memory.height_factor == 2.2 and task.target.pose is pose
    default = SprayTask(TaskConfig(), robot_arm, CAMERA, pf, tool_yaw=0.97)
    assert default.memory.height_factor == HEIGHT_FACTOR and default.target.pose is COMPUTED_POSE


def _file(tmp_path, **changes):
    taught = teach_from_samples(
        [[300.0, 210.0, 150.0, 200.0]], CAMERA, 0.126, "truth", date="2026-12-17T20:00:00+00:00"
    )
    data = taught.to_dict()
    body = data["taught_s_star"]
    for key, value in changes.items():
        if value is None:
            body.pop(key)
        else:
            body[key] = value
    path = tmp_path / "t.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_the_file_round_trips_and_says_its_fields(tmp_path):
    taught = load_taught(_file(tmp_path))
    assert (taught.u, taught.v, taught.s3, taught.enclosing_diameter) == (300.0, 210.0, 150.0, 200.0)
    assert taught.diameter == pytest.approx(200.0 * 0.126 / 566.0)
    assert taught.camera == CAMERA and taught.height_source == "truth" and taught.frames == 1
    text = save_taught(tmp_path / "again.yaml", taught).read_text()
    assert load_taught(tmp_path / "again.yaml") == taught
    for key in ("u:", "v:", "s3:", "diameter:", "nozzle_height:", "camera:", "fx:", "date:"):
        assert key in text
    assert spray_pose_from_file("") is COMPUTED_POSE


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"version": 2}, "version 2"),
        ({"u": None}, "missing u"),
        ({"extra": 1}, "unknown keys extra"),
        ({"u": 900.0}, "outside the 640x480 image"),
        ({"nozzle_height": -0.1}, "nozzle_height must be a positive"),
        ({"nozzle_height": 2.0}, "(h − h1)/d"),
        ({"s3": "big"}, "bad value"),
        ({"height_source": "guess"}, "height_source"),
        ({"camera": {"width": 640, "height": 480, "fx": 0.0, "fy": 566.0, "cx": 1.0, "cy": 1.0}}, "focal lengths"),
    ],
)
def test_a_bad_file_is_refused_with_a_clear_error(tmp_path, changes, message):
    path = _file(tmp_path, **changes)
    with pytest.raises(InvalidInputError, match="taught s\\* file") as err:
        load_taught(path)
    assert message in str(err.value)


def test_a_missing_or_broken_file_is_refused(tmp_path):
    with pytest.raises(InvalidInputError, match="No such file"):
        load_taught(tmp_path / "none.yaml")
    (tmp_path / "bad.yaml").write_text("taught_s_star: [1, 2\n")
    with pytest.raises(InvalidInputError, match="not YAML"):
        load_taught(tmp_path / "bad.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n")
    with pytest.raises(InvalidInputError, match="no 'taught_s_star'"):
        load_taught(tmp_path / "list.yaml")
    with pytest.raises(InvalidInputError, match="no valid feature samples"):
        teach_from_samples([], CAMERA, 0.1, "typed")


def test_keys_jog_the_camera_in_its_optical_frame():
    jog = Jog(speed=0.02, step=1.25, max_speed=0.03)
    jog.apply(parse_key("b\n"))
    assert np.allclose(jog.twist(), [0, 0, 0.02, 0, 0, 0])  # down, towards the leaf: +z optical
    jog.apply(parse_key("q"))
    assert np.allclose(jog.twist(), [0, 0, 0.025, 0, 0, 0])
    jog.apply(parse_key("q"))
    assert jog.speed == 0.03  # bounded
    jog.apply(parse_key("l"))
    assert np.allclose(jog.twist(), [0.03, 0, 0, 0, 0, 0])  # the image's right: +x
    jog.apply(parse_key("i"))
    assert np.allclose(jog.twist(), [0, -0.03, 0, 0, 0, 0])  # the image's top: -y
    jog.apply(parse_key("z"))
    assert jog.speed == pytest.approx(0.024)
    for stop in ("k", "s", "r", "x"):
        jog.apply(parse_key("t"))
        assert jog.twist()[2] < 0
        jog.apply(parse_key(stop))
        assert not np.any(jog.twist())
    assert set(JOG_KEYS) == {"i", ",", "j", "l", "t", "b"}


def test_key_lines_parse_with_heights_and_refuse_what_they_do_not_know():
    assert parse_key("   ") is None
    assert parse_key("r").kind == "record" and parse_key("r").height is None
    assert parse_key("r 0.126").height == 0.126
    assert parse_key("h 0.2").kind == "height" and parse_key("h 0.2").height == 0.2
    for bad, what in [("w", "unknown key"), ("h", "give the height"), ("h abc", "a number"), ("r -1", "(0, 2")]:
        with pytest.raises(InvalidInputError, match=what.replace("(", "\\(")):
            parse_key(bad)


def test_the_truth_height_is_over_the_leaf_nearest_the_nozzle():
    leaves = [(0, (0.0, -0.3, 0.1)), (1, (0.5, -0.3, 0.15)), (2, (0.52, -0.4, 0.05))]
    assert taught_nozzle_height_from_truth((0.49, -0.31, 0.3), leaves) == (pytest.approx(0.15), 1)
    with pytest.raises(InvalidInputError, match="no leaves"):
        taught_nozzle_height_from_truth((0, 0, 0), [])


def test_the_teach_parameter_file_lists_exactly_the_teleop_settings():
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "src" / "spray_planner" / "config" / "teach.yaml"
    values = params_file_values(path, "teach_teleop")
    assert set(values) == {s.name for s in describe(TeachConfig)}
    from_values(TeachConfig, values, where=str(path))  # raises ConfigError naming a bad key


def test_a_taught_pose_outside_any_spray_pose_is_refused():
    with pytest.raises(InvalidInputError, match="outside"):
        TaughtSStar(300, 200, 150, 200, 0.1, 0.04, "typed", 1, CAMERA, "x")  # (h − h1)/d = 0.4
    with pytest.raises(InvalidInputError, match="height factor"):
        SprayPose((0.0, 0.0), 0.0)


def _keys(q, n):
    return [q.get(timeout=5.0) for _ in range(n)]


def test_keys_are_read_from_lines_and_the_end_of_input_is_said():
    import io

    reader = KeyReader("lines", io.StringIO("b\nk\nr 0.126\n"))
    assert _keys(reader.start(), 4) == ["b\n", "k\n", "r 0.126\n", None]


def test_keys_are_read_as_presses_from_a_terminal_and_its_settings_restored():
    import os
    import pty
    import termios

    master, slave = pty.openpty()
    with os.fdopen(slave, "r") as stream:
        before = termios.tcgetattr(slave)
        reader = KeyReader("terminal", stream)
        q = reader.start()
        assert not termios.tcgetattr(slave)[3] & termios.ICANON  # key presses, no line editing
        os.write(master, b"bq")
        assert _keys(q, 2) == ["b", "q"]
        os.write(master, b"h")
        deadline = time.monotonic() + 5.0
        while not termios.tcgetattr(slave)[3] & termios.ICANON:  # the prompt switches the terminal to lines
            assert time.monotonic() < deadline
            time.sleep(0.01)
        os.write(master, b"0.126\n")
        assert _keys(q, 1) == ["h 0.126"]
        os.write(master, b"k\x04")  # Ctrl-D: the end
        assert _keys(q, 2) == ["k", None]
        reader.close()
        assert termios.tcgetattr(slave) == before
    os.close(master)


@pytest.mark.slow
def test_the_closed_loop_with_a_file_taught_at_the_computed_s_star_runs_as_without_it(tmp_path):
    """The planner's parameter end to end through the shipped graph's configuration (spray_eval.closed_loop: the
    nodes' cores in one process): the same sprays, to rounding."""
    from spray_eval import closed_loop, configuration

    s = desired_features(CAMERA, 0.045, 0.7)
    taught = teach_from_samples([[*s, CAMERA.fx / HEIGHT_FACTOR]], CAMERA, HEIGHT_FACTOR * 0.045, "typed")
    path = save_taught(tmp_path / "computed.yaml", taught)
    scenario = closed_loop.LoopConfig(
        seed=2,
        overrides={
            "row": {"num_leaves": 1, "first_leaf_x": 0.6},
            "platform": {"speed_profile": {"type": "constant", "speed": 0.12}},
        },
    )
    plain = closed_loop.run(scenario, configuration.resolve())
    with_file = closed_loop.run(scenario, configuration.resolve([f"planner.taught_s_star_file={path}"]))
    assert plain.summary["sprayed"] == with_file.summary["sprayed"] == 1
    for key, value in plain.summary.items():
        assert with_file.summary[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
    # ... and the file is read: taught lower, at 2.5 d, the nozzle sprays lower (the evaluator judges 2.8 d)
    low = SprayPose(tuple(NOZZLE_IN_CAMERA[:2]), 2.5)
    s = desired_features(CAMERA, 0.045, 0.7, low)
    taught = teach_from_samples([[*s, CAMERA.fx / 2.5]], CAMERA, 2.5 * 0.045, "typed")
    path = save_taught(tmp_path / "low.yaml", taught)
    lower = closed_loop.run(scenario, configuration.resolve([f"planner.taught_s_star_file={path}"]))
    assert lower.summary["sprayed"] == 1
    # (the evaluator's height error is relative to the nozzle's height above the ground, h1 + 2.8 d: 0.3 d of it is
    # 4-8 % for this row's leaves)
    assert lower.summary["mean_height"] > max(0.03, 3.0 * plain.summary["mean_height"]), (lower.summary, plain.summary)
