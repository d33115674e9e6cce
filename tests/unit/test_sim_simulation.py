"""spray_sim.simulation: event schedule, latency model, end conditions, determinism, truth vs rendering."""

import numpy as np
import pytest

from spray_core import transforms as tf
from spray_core.arm_model import NOZZLE_IN_CAMERA
from spray_sim.arm_dynamics import ArmDynamicsConfig
from spray_sim.scenario import load_scenario
from spray_sim.simulation import SimConfig, Simulation

SMALL = {"soil": {"tile_size": 512}, "row": {"num_leaves": 3}}


def _sim(seed=0, overrides=None, **cfg):
    sc = load_scenario(None, seed=seed, overrides={**SMALL, **(overrides or {})})
    return Simulation(sc, SimConfig(**cfg))


def _run_until(sim, t_ns):
    events = []
    while sim.next_event_ns() <= t_ns:
        events.append(sim.advance())
    return events


def test_event_rates_over_one_second():
    sim = _sim()
    events = _run_until(sim, 999_999_999)
    counts = {e: sum(e in ev for _, ev in events) for e in ("joint_state", "hand", "scene", "truth")}
    assert counts == {"joint_state": 125, "hand": 30, "scene": 10, "truth": 30}
    hand_times = [t for t, ev in events if "hand" in ev]
    assert hand_times[:3] == [0, 33_333_333, 66_666_667]


def test_command_latency_frame_period_plus_10ms():
    sim = _sim(arm=ArmDynamicsConfig(motor_time_constant=0.0, encoder_noise=0.0))
    _run_until(sim, 100_000_000)  # to the hand frame at t = 100 ms
    assert sim.t_ns == 100_000_000
    eff = sim.push_command(sim.t_ns, [0.3, 0.0, 0.0, 0.0])
    assert eff == 100_000_000 + 33_333_333 + 10_000_000
    qd = []
    while sim.t_ns < 160_000_000:
        sim.advance()
        qd.append((sim.t_ns, sim.arm.qd[0]))
    before = [v for t, v in qd if t <= eff]
    after = [v for t, v in qd if t >= eff + 2_000_000]
    assert max(before) == 0.0
    assert min(after) > 0.0


def test_a_slow_actuator_in_lockstep_is_no_stale_sender():
    """Lockstep, command_latency 0.06 s: a command answering its frame at once acts 93 ms after the frame, beyond
    the stale age (67 ms), but it was sent in time (the physics waited for it): it acts and is not refused. One
    that arrives once the physics has gone on past the stale age is refused."""
    sim = _sim(command_latency=0.060, arm=ArmDynamicsConfig(motor_time_constant=0.0, encoder_noise=0.0))
    _run_until(sim, 100_000_000)
    eff = sim.push_command(sim.t_ns, [0.3, 0.0, 0.0, 0.0])
    assert eff - 100_000_000 > sim.config.stale_command_age * 1e9
    while sim.t_ns < eff + 5_000_000:
        sim.advance()
    assert sim.arm.qd[0] > 0.0 and sim.arm.stale_refused == 0
    late_stamp = sim.t_ns - 80_000_000  # answers a frame 80 ms back: stale when it arrives now
    sim.push_command(late_stamp, [0.9, 0.0, 0.0, 0.0])
    while sim.t_ns < late_stamp + 33_333_333 + 60_000_000 + 5_000_000:
        sim.advance()
    assert sim.arm.stale_refused == 1


def test_end_conditions():
    sim = _sim(max_sim_time=0.5)
    _run_until(sim, 499_999_999)
    assert sim.finished() is None
    _run_until(sim, 500_000_000)
    assert "max_sim_time" in sim.finished()
    fast = _sim(overrides={"platform": {"speed_profile": {"type": "constant", "speed": 3.0}}})
    _run_until(fast, 2_000_000_000)
    assert "last leaf" in fast.finished()


def test_images_are_deterministic_from_the_seed():
    a, b, c = _sim(seed=7), _sim(seed=7), _sim(seed=8)
    for s in (a, b, c):
        _run_until(s, 200_000_000)
    ia, ib, ic = a.render("hand"), b.render("hand"), c.render("hand")
    assert ia.shape == (480, 640, 3) and ia.dtype == np.uint8
    assert np.array_equal(ia, ib)
    assert not np.array_equal(ia, ic)
    scene = a.render("scene")
    assert scene.shape == (966, 1296, 3)


def test_hand_feature_truth_matches_the_rendered_blob():
    sim = _sim(overrides={"row": {"first_leaf_x": 0.14, "num_leaves": 1}}, pixel_noise=False)
    leaf = sim.leaves[0]
    target = leaf.leaf.position + [0.0, 0.0, 2.8 * leaf.diameter]
    p = tf.apply(tf.invert(sim.world_from_arm_base()), target)
    sim.arm.q = sim.model.inverse_kinematics(p, yaw=0.0, frame="hand_camera_optical")
    truth = sim.hand_features_truth()
    assert [f.leaf_id for f in truth] == [0] and truth[0].fully_visible
    f = truth[0].features
    # the 3-D centroid is imaged at the principal point; the tilted leaf's image centroid is a pixel or so off
    assert f.xg == pytest.approx(319.5, abs=2.0) and f.yg == pytest.approx(239.5, abs=2.0)
    assert truth[0].depth == pytest.approx(2.8 * leaf.diameter, rel=0.05)  # tilt moves the centroid depth
    img = sim.render("hand")
    mask = (img[..., 1].astype(int) - img[..., 0].astype(int)) > 40
    vv, uu = np.nonzero(mask)
    assert abs(uu.mean() - f.xg) < 1.0 and abs(vv.mean() - f.yg) < 1.0
    spray = sim.spray()
    assert spray.leaf_id == 0 and spray.valid
    # the nozzle is NOZZLE_IN_CAMERA from the camera: the spot is about that far from the centroid
    assert spray.distance == pytest.approx(np.hypot(*NOZZLE_IN_CAMERA[:2]), abs=0.005)
