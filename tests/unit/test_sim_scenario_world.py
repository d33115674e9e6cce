"""spray_sim scenario + crop row + spray geometry: determinism, configured ranges, analytic spray spot."""

import numpy as np
import pytest

from spray_core import transforms as tf
from spray_core.arm_model import REACH_AZIMUTH, ArmModel
from spray_core.errors import InvalidInputError
from spray_core.robot import RobotGeometry
from spray_core.scene import Leaf, leaf_outline
from spray_sim.scenario import load_scenario
from spray_sim.world import CropLeaf, make_row, ray_plane_intersection, spray_truth


def test_row_is_deterministic_from_the_seed():
    a = make_row(load_scenario(None, seed=3))
    b = make_row(load_scenario(None, seed=3))
    c = make_row(load_scenario(None, seed=4))
    assert np.allclose([lf.leaf.position for lf in a], [lf.leaf.position for lf in b])
    assert np.allclose(a[0].leaf.outline, b[0].leaf.outline)
    assert not np.allclose([lf.leaf.position for lf in a], [lf.leaf.position for lf in c])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_row_respects_the_configured_ranges(seed):
    sc = load_scenario(None, seed=seed, overrides={"row": {"num_leaves": 40}})
    row = make_row(sc)
    cfg = sc.row
    assert len(row) == 40
    pos = np.array([lf.leaf.position for lf in row])
    d = np.array([lf.diameter for lf in row])
    assert np.all((d >= cfg["diameter"][0] - 1e-9) & (d <= cfg["diameter"][1] + 1e-9))
    gaps = np.diff(pos[:, 0])
    assert np.all((gaps >= cfg["spacing"][0]) & (gaps <= cfg["spacing"][1]))
    lateral = np.abs(np.diff(pos[:, 1]))  # alternating: neighbours 30-50 mm apart
    assert np.all((lateral >= 0.030 - 1e-9) & (lateral <= 0.050 + 1e-9))
    assert np.all(np.abs(pos[:, 1] - cfg["row_y"]) <= cfg["lateral_offset"][1] + 1e-12)
    h1 = np.array([lf.canopy_height for lf in row])
    assert np.allclose(h1, pos[:, 2])
    assert np.all((h1 >= 0.05) & (h1 <= 0.20))
    tilt = np.array([[lf.leaf.roll, lf.leaf.pitch] for lf in row])
    assert np.all(np.abs(tilt) <= np.deg2rad(10.0) + 1e-9)
    assert np.ptp([lf.leaf.yaw for lf in row]) > 2.0  # irregular orientation
    assert np.allclose([lf.desired_nozzle_height for lf in row], h1 + 2.8 * d)


def test_leaves_are_not_discs():
    row = make_row(load_scenario(None, seed=0))
    for lf in row[:5]:
        r = np.linalg.norm(lf.leaf.outline, axis=1)
        assert r.max() / r.min() > 1.3


def test_default_row_lies_in_the_arms_spray_region():
    """A leaf passing the arm can be sprayed from h = h1 + 2.8 d with the joints inside their limits."""
    sc = load_scenario(None, seed=0)
    model = ArmModel()
    base_from_arm = sc.base_from_arm
    reached = 0
    row = make_row(sc)
    for lf in row:
        for ahead in (-0.12, 0.0, 0.12):  # leaf this far ahead of the waist axis, in base_link x
            world_from_base = tf.make_transform(None, [lf.leaf.position[0] - ahead, 0.0, 0.0])
            target = lf.leaf.position + [0.0, 0.0, 2.8 * lf.diameter]
            p = tf.apply(tf.invert(world_from_base @ base_from_arm), target)
            assert REACH_AZIMUTH[0] <= np.arctan2(p[1], p[0]) <= REACH_AZIMUTH[1]
            q = model.inverse_kinematics(p, yaw=0.0)
            assert model.within_limits(q, margin=0.05)
            reached += 1
    assert reached == 3 * len(row)
    assert model.within_limits(sc.initial_q, margin=0.1)


def test_geometry_comes_from_the_shared_robot_file_unless_overridden():
    robot = RobotGeometry.load()
    sc = load_scenario(None)
    assert np.allclose(sc.base_from_arm, robot.base_from_arm)
    assert np.allclose(sc.scene.base_from_camera, robot.base_from_scene_camera)
    assert sc.row["row_y"] == robot.row_y
    own = load_scenario(
        None,
        overrides={
            "row": {"row_y": -0.3},
            "arm": {"mount_rpy": [0, 0, 0]},
            "cameras": {"scene": {"mount_xyz": [0.1, -0.3, 0.6]}},
        },
    )
    assert own.row["row_y"] == -0.3 and np.allclose(own.base_from_arm[:3, :3], np.eye(3))
    assert np.allclose(own.scene.base_from_camera[:3, 3], [0.1, -0.3, 0.6])


def test_bad_scenarios_are_rejected():
    with pytest.raises(InvalidInputError):
        load_scenario(None, overrides={"row": {"spacing": [0.6, 0.4]}})
    with pytest.raises(InvalidInputError):
        load_scenario(None, overrides={"row": {"lateral_mode": "zigzag"}})
    with pytest.raises(InvalidInputError):
        load_scenario("/nonexistent/scenario.yaml")
    with pytest.raises(InvalidInputError, match="leaf_width_ratio"):
        load_scenario(None, overrides={"row": {"leaf_width_ratio": [0.5, 1.5]}})


@pytest.mark.parametrize(
    "overrides, key",
    [
        ({"row": {"num_leafs": 3}}, "'row.num_leafs'"),  # a typo fails, it is not ignored
        ({"platfrom": {}}, "'platfrom'"),
        ({"platform": {"jolts": {"max_pich": 0.1}}}, "'platform.jolts.max_pich'"),
        ({"cameras": {"hand": {"fps": 60}}}, "'cameras.hand.fps'"),
    ],
)
def test_unknown_scenario_keys_are_rejected_with_the_known_ones(overrides, key):
    with pytest.raises(InvalidInputError, match=f"unknown scenario key {key}") as exc:
        load_scenario(None, overrides=overrides)
    assert "known here:" in str(exc.value)


def test_the_documented_optional_keys_are_accepted():
    sc = load_scenario(
        None,
        overrides={
            "row": {"row_y": -0.30},
            "arm": {"initial_q": [-0.5, -1.0, 1.4, 0.2]},
            "platform": {"speed_profile": {"type": "constant", "speed": 0.2}},
        },
    )
    assert sc.row["row_y"] == -0.30 and np.allclose(sc.initial_q, [-0.5, -1.0, 1.4, 0.2])


def test_the_leaf_width_ratio_sets_the_elongation():
    def aspect(lf):  # length / width of the outline along its principal axes
        pts = lf.leaf.outline - lf.leaf.outline.mean(axis=0)
        ev = np.linalg.eigvalsh(np.cov(pts.T))
        return float(np.sqrt(ev[1] / ev[0]))

    round_row = make_row(load_scenario(None, seed=3, overrides={"row": {"leaf_width_ratio": [0.95, 1.0]}}))
    long_row = make_row(load_scenario(None, seed=3, overrides={"row": {"leaf_width_ratio": [0.30, 0.35]}}))
    assert max(aspect(lf) for lf in round_row) < 1.4 < 2.4 < min(aspect(lf) for lf in long_row)


def test_spray_spot_on_a_tilted_leaf_analytic():
    theta = np.deg2rad(8.0)
    leaf = Leaf(leaf_outline(0.05), position=[0.0, 0.0, 0.1], pitch=theta)
    crop = CropLeaf(leaf, 0.1)
    nozzle = tf.make_transform(tf.rot_x(np.pi), [0.01, 0.02, 0.3])  # z axis down
    truth = spray_truth([crop], nozzle)
    # plane: sin(theta) x + cos(theta) (z - 0.1) = 0 on the vertical line x = 0.01, y = 0.02
    assert truth.valid
    assert np.allclose(truth.spot, [0.01, 0.02, 0.1 - 0.01 * np.tan(theta)], atol=1e-12)
    assert truth.distance == pytest.approx(np.hypot(0.01, 0.02), abs=1e-12)
    assert truth.nozzle_height == pytest.approx(0.3)
    assert truth.desired_height == pytest.approx(0.1 + 2.8 * leaf.diameter)
    assert truth.relative_height_error == pytest.approx((0.3 - truth.desired_height) / truth.desired_height)
    # a tilted spray (platform jolt) moves the spot by height * tan(tilt)
    tilted = tf.make_transform(tf.rot_y(0.02) @ tf.rot_x(np.pi), [0.0, 0.0, 0.3])
    spot = spray_truth([CropLeaf(Leaf(leaf_outline(0.05), position=[0, 0, 0.1]), 0.1)], tilted).spot
    assert spot[0] == pytest.approx(-0.2 * np.tan(0.02), abs=1e-12)


def test_ray_plane_rejects_parallel_and_behind():
    with pytest.raises(InvalidInputError):
        ray_plane_intersection([0, 0, 1], [1, 0, 0], [0, 0, 0], [0, 0, 1])
    with pytest.raises(InvalidInputError):
        ray_plane_intersection([0, 0, 1], [0, 0, 1], [0, 0, 0], [0, 0, 1])
