"""spray_sim.platform: speed profiles, jolts (bounds, spacing, shape), pose/velocity consistency."""

import numpy as np
import pytest

from spray_core.errors import InvalidInputError
from spray_sim.platform import PlatformMotion, SpeedProfile
from spray_sim.scenario import load_scenario


def test_ramps_distance_matches_numerical_integration():
    prof = SpeedProfile([[0.0, 0.0], [1.0, 0.15], [4.0, 0.15], [5.0, 0.3]])
    ts = np.linspace(0.0, 8.0, 80001)
    v = np.array([prof.speed(t) for t in ts])
    x_num = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(ts))])
    x = np.array([prof.distance(t) for t in ts])
    assert np.max(np.abs(x - x_num)) < 1e-7
    assert prof.speed(100.0) == pytest.approx(0.3)


@pytest.mark.parametrize("s", [0.01, 0.075, 0.3, 0.6, 1.5, 10.0])
def test_time_at_distance_inverts_distance(s):
    prof = SpeedProfile([[0.0, 0.0], [1.0, 0.15], [4.0, 0.15], [5.0, 0.3]])
    assert prof.distance(prof.time_at_distance(s)) == pytest.approx(s, abs=1e-9)


def test_steps_and_constant_profiles():
    steps = SpeedProfile.from_config({"type": "steps", "knots": [[0.0, 0.1], [2.0, 0.3]]})
    assert steps.speed(1.99) == pytest.approx(0.1)
    assert steps.speed(2.01) == pytest.approx(0.3)
    assert steps.distance(3.0) == pytest.approx(0.2 + 0.3)
    const = SpeedProfile.from_config({"type": "constant", "speed": 0.25})
    assert const.distance(4.0) == pytest.approx(1.0)
    assert const.time_at_distance(1.0) == pytest.approx(4.0)
    with pytest.raises(InvalidInputError):
        SpeedProfile([[0.0, -0.1]])
    with pytest.raises(InvalidInputError):
        SpeedProfile.from_config({"type": "warp"})


def _platform(seed=0, speed=0.3):
    sc = load_scenario(None, seed=seed, overrides={"platform": {"speed_profile": {"type": "constant", "speed": speed}}})
    return sc, PlatformMotion.from_scenario(sc, max_distance=30.0)


@pytest.mark.parametrize("seed", [0, 5])
def test_jolts_within_configured_bounds(seed):
    sc, plat = _platform(seed)
    cfg = sc.platform["jolts"]
    jolts = plat.jolts
    gaps = np.diff([j.at_distance for j in jolts])
    assert len(jolts) >= 25
    assert np.all((gaps >= cfg["spacing"][0]) & (gaps <= cfg["spacing"][1]))
    assert 0.5 <= np.mean(gaps) <= 1.0
    for j in jolts:
        assert cfg["duration"][0] <= j.duration <= cfg["duration"][1]
        assert 0 < j.dz <= cfg["max_dz"]
        assert abs(j.pitch) <= cfg["max_pitch"] and abs(j.roll) <= cfg["max_roll"]
    ts = np.arange(0.0, 100.0, 0.002)
    states = np.array([plat.jolt_state(t)[0] for t in ts])
    assert np.max(states[:, 0]) <= 0.008 + 1e-12 and np.max(states[:, 0]) > 0.004
    assert np.max(np.abs(states[:, 1:])) <= np.deg2rad(2.0) + 1e-12
    assert np.min(states[:, 0]) >= 0.0  # bumps, smooth: starts and ends at zero
    j = jolts[0]
    assert plat.jolt_state(j.t0 + 1e-6)[0][0] < 1e-6 and plat.jolt_state(j.t0 + j.duration / 2)[0][0] == pytest.approx(
        j.dz
    )


def test_pose_is_a_pure_function_of_time_and_seed():
    _, a = _platform(2)
    _, b = _platform(2)
    for t in (0.5, 3.3, 17.0, 3.3):
        assert np.allclose(a.pose(t), b.pose(t))


def test_velocity_matches_finite_difference_of_the_pose():
    _, plat = _platform(1)
    j = plat.jolts[1]
    for t in (j.t0 + 0.3 * j.duration, j.t0 + 0.7 * j.duration, 1.0):
        h = 1e-6
        dT = (plat.pose(t + h) - plat.pose(t - h)) / (2 * h)
        lin, ang = plat.velocity(t)
        assert np.allclose(dT[:3, 3], lin, atol=1e-6)
        R = plat.pose(t)[:3, :3]
        W = dT[:3, :3] @ R.T  # skew(omega) in odom
        assert np.allclose([W[2, 1], W[0, 2], W[1, 0]], ang, atol=1e-6)
    lin_b, _ = plat.velocity_in_base(1.0)
    assert lin_b[0] == pytest.approx(0.3)
