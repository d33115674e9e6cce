"""The kinematic ceiling (spray_eval.kinematic_ceiling) on analytic cases."""

import numpy as np
import pytest

from spray_eval.kinematic_ceiling import (
    ArmAlongRow,
    arms_in_a_line,
    greedy_assignment,
    greedy_sprays,
    rest_to_rest_time,
    spray_stretch,
)


def test_rest_to_rest_time_bang_bang_and_trapezoid():
    # Bang-bang: D = 0.5 m at 2 m/s² takes 2 √(0.25) = 1 s, peak 1 m/s (below the bound).
    assert rest_to_rest_time(0.5, 2.0, 5.0) == pytest.approx(1.0)
    # Trapezoid: bound 0.5 m/s, a = 2: 0.25 s up, 0.25 s down (0.125 m), 0.375 m at 0.5 m/s (0.75 s): 1.25 s.
    assert rest_to_rest_time(0.5, 2.0, 0.5) == pytest.approx(1.25)
    assert rest_to_rest_time(0.0, 2.0, 0.5) == 0.0


def test_every_leaf_when_the_spacing_leaves_time_and_every_other_when_not():
    arm = ArmAlongRow(x_min=-0.25, x_max=0.25, accel=2.0, speed=0.6)
    # 0.1 m/s, 0.5 m apart: 5 s per leaf, far more than 0.5 s spray + 1 s move.
    assert greedy_sprays([0.5, 1.0, 1.5, 2.0], 0.1, arm) == [0, 1, 2, 3]
    # 0.5 m/s, 0.4 m apart (0.8 s per leaf): after leaf 0 (sprayed 0.1-0.6 s) the move to leaf 1 (0.89 s) ends
    # at 1.49 s, too late for its spray to end in the stretch; the move to leaf 2 (0.8 m, 1.28 s at the 1.1 m/s
    # relative bound) lets it spray 1.88-2.38 s, ending at -0.09 m: every other leaf.
    done = greedy_sprays(np.arange(0.3, 3.0, 0.4), 0.5, arm)
    assert done[:2] == [0, 2] and all(b - a >= 2 for a, b in zip(done, done[1:], strict=False))
    # A spray longer than the stretch allows: nothing.
    assert greedy_sprays([0.5, 1.0], 0.5, arm, spray=1.1) == []


def test_settling_time_costs_leaves_and_bad_input_is_refused():
    arm = ArmAlongRow(x_min=-0.25, x_max=0.25, accel=1.8, speed=0.6)
    xs = np.arange(0.4, 6.0, 0.5)
    assert len(greedy_sprays(xs, 0.3, arm, settle=0.6)) < len(greedy_sprays(xs, 0.3, arm))
    with pytest.raises(ValueError):
        greedy_sprays(xs, 0.0, arm)


def test_two_arms_in_a_line_take_the_leaves_one_arm_must_skip():
    """The row of the every-other-leaf case above (7 leaves 0.4 m apart at 0.5 m/s, the last one too late for
    the front arm's stretch): one arm sprays leaves 0, 2, 4; a second arm behind it takes the ones the first
    cannot reach in time, the two alternating (0, 2, 4 front; 1, 3, 5 rear)."""
    arm = ArmAlongRow(x_min=-0.25, x_max=0.25, accel=2.0, speed=0.6)
    xs = np.arange(0.3, 3.0, 0.4)
    layout = arms_in_a_line(arm, 2)
    assert [(a.x_min, a.x_max) for a in layout] == [(-0.25, 0.25), (-0.75, -0.25)]
    one = greedy_sprays(xs, 0.5, arm)
    assert one == [0, 2, 4]
    assert greedy_assignment(xs, 0.5, layout) == [(0, 0), (1, 1), (2, 0), (3, 1), (4, 0), (5, 1)]
    # with one arm greedy_assignment is greedy_sprays
    assert [i for i, _ in greedy_assignment(xs, 0.5, [arm])] == one
    # more arms never spray fewer leaves (random rows)
    rng = np.random.default_rng(3)
    for _ in range(20):
        row = np.sort(rng.uniform(0.3, 6.0, 12))
        counts = [len(greedy_assignment(row, 0.75, arms_in_a_line(arm, n))) for n in (1, 2, 3)]
        assert counts[0] <= counts[1] <= counts[2]


def test_a_leaf_goes_to_the_arm_with_the_most_time_to_spare():
    """A lone leaf: both arms would spray it as it enters their stretch, with the same time to spare, and the tie
    goes to the front arm (the one it meets first). A leaf right behind it: the front arm, busy with the first
    and then moving, would have less time to spare than the idle rear arm, which takes it."""
    arm = ArmAlongRow(x_min=-0.25, x_max=0.25, accel=2.0, speed=0.6)
    front, rear = arms_in_a_line(arm, 2, gap=0.1)
    assert rear.x_max == pytest.approx(-0.35) and rear.x_min == pytest.approx(-0.85)
    assert greedy_assignment([0.5], 0.5, [front, rear]) == [(0, 0)]
    assert greedy_assignment([0.5, 0.7], 0.5, [front, rear]) == [(0, 0), (1, 1)]
    with pytest.raises(ValueError):
        arms_in_a_line(arm, 0)
    with pytest.raises(ValueError):
        greedy_assignment([0.5], 0.5, [])


def test_a_jolt_spoils_a_spray_by_its_lever_and_what_the_arm_cannot_follow():
    from spray_eval.kinematic_ceiling import jolt_free_start, spoiling_jolts
    from spray_sim.platform import Jolt

    pitch = Jolt(t0=1.0, duration=0.2, dz=0.0, pitch=0.0349, roll=0.0, at_distance=0.0)
    d, h, accel = 0.04, 0.112, 1.8  # leaf, nozzle height 2.8 d, the arm's acceleration along the row
    follow = accel * 0.2**2 / (2 * np.pi**2)  # 3.6 mm of a 0.2 s bump
    # at the pivot (x = 0) the pitch moves the spot only across, as a point at the leaf's height, 0.1 m: 3.5 mm
    # < 0.1 d + follow, and the nozzle up by nothing
    assert spoiling_jolts([pitch], (0.0, -0.3, 0.1), d, h, accel) == []
    # 0.475 m ahead: 0.475·sin(2°) = 16.6 mm up, beyond 5 % h (5.6 mm) + follow
    assert spoiling_jolts([pitch], (0.475, -0.3, 0.1), d, h, accel) == [(1.0, 1.2)]
    assert 0.475 * np.sin(0.0349) - follow > 0.05 * h
    # a spray that would overlap the jolt starts after it, settled again; one clear of it keeps its start
    assert jolt_free_start(0.7, 0.5, [(1.0, 1.2)], settle=0.2) == pytest.approx(1.4)
    assert jolt_free_start(1.5, 0.5, [(1.0, 1.2)], settle=0.2) == 1.5
    assert jolt_free_start(0.0, 0.5, [(0.4, 0.6), (1.0, 1.2)]) == pytest.approx(1.2)  # the gap is too short


@pytest.mark.parametrize(
    "jolt_amp, leaf",
    [
        ((0.0, 0.0349, 0.0), (0.0, -0.31, 0.15)),  # pitch above the pivot
        ((0.0, 0.0349, 0.0), (0.475, -0.31, 0.05)),  # pitch, the front arm of two
        ((0.0, 0.0, -0.07), (-0.2, -0.34, 0.12)),  # harsh roll
        ((0.016, -0.05, 0.06), (-0.475, -0.28, 0.08)),  # everything at once, the rear arm
    ],
)
def test_the_jolt_offsets_are_the_simulators_spot_and_nozzle_height(jolt_amp, leaf):
    """`jolt_offsets` against the simulator's own geometry: the platform's pose at the jolt's peak
    (spray_sim.platform.PlatformMotion) carrying a nozzle held over the leaf, its spray axis met with the leaf's
    plane (spray_sim.world.ray_plane_intersection, as spray_truth does), and the nozzle's world height."""
    from spray_eval.kinematic_ceiling import jolt_offsets
    from spray_sim.platform import Jolt, PlatformMotion, SpeedProfile
    from spray_sim.world import ray_plane_intersection

    dz, pitch, roll = jolt_amp
    jolt = Jolt(t0=1.0, duration=0.2, dz=dz, pitch=pitch, roll=roll, at_distance=0.0)
    platform = PlatformMotion(SpeedProfile([[0.0, 0.0]]), [jolt])  # standing at odom's origin
    h = 0.13
    base_from_nozzle = np.eye(4)
    base_from_nozzle[:3, :3] = np.diag([1.0, -1.0, -1.0])  # the spray axis (the nozzle's z) down
    base_from_nozzle[:3, 3] = np.add(leaf, (0.0, 0.0, h))
    world_from_nozzle = platform.pose(1.1) @ base_from_nozzle  # the bump's peak
    assert np.allclose(platform.pose(0.5), np.eye(4))  # level before it: the leaf's base_link point is its odom one
    spot = ray_plane_intersection(world_from_nozzle[:3, 3], world_from_nozzle[:3, 2], leaf, (0.0, 0.0, 1.0))
    across, up = jolt_offsets(jolt, leaf, h)
    assert across == pytest.approx(float(np.hypot(*(spot[:2] - np.asarray(leaf)[:2]))), abs=2e-4)
    assert up == pytest.approx(float(world_from_nozzle[2, 3] - (leaf[2] + h)), abs=1e-9)
    assert across > 1e-3 or up > 1e-3  # every case moves something


def test_a_spray_starts_and_ends_the_braking_room_inside_the_stretch():
    """spray_stretch against its definition, by brute force: of many random nozzle trajectories along x with
    |x''| <= a that stay inside the stretch and end moving with the leaf (-v), none ends further forward than
    x_max - v²/2a, and the time-optimal one (from rest at x_max, full braking backwards) ends right there. The
    same bound at the back by symmetry; a stretch shorter than both rooms leaves nothing."""
    from spray_eval.kinematic_ceiling import spray_stretch

    x_min, x_max, v, a = -0.25, 0.25, 0.45, 1.8
    lo, hi = spray_stretch((x_min, x_max), v, a)
    assert hi == pytest.approx(x_max - v**2 / (2 * a)) and lo == pytest.approx(x_min + v**2 / (2 * a))
    dt, steps = 0.005, 120
    rng = np.random.default_rng(3)
    best = -np.inf
    for _ in range(3000):
        acc = rng.choice([-a, 0.0, a], size=steps) * rng.uniform(0.5, 1.0)
        acc[-rng.integers(1, steps) :] = -a  # end with braking backwards, as a rendezvous does
        vel = rng.uniform(0.0, 0.2) + np.cumsum(acc) * dt  # from rest or moving forward: a history inside
        x = x_max - rng.uniform(0.0, 0.1) + np.cumsum(vel) * dt
        k = np.flatnonzero(vel <= -v)  # the first moment it moves with the leaf
        if k.size and np.all(x[: k[0] + 1] <= x_max):
            best = max(best, x[k[0]])
    assert hi - 0.005 < best <= hi + 0.003  # the best of them comes within a few mm of it, none beyond
    t = v / a  # the time-optimal trajectory
    assert x_max - 0.5 * a * t**2 == pytest.approx(hi)
    assert spray_stretch((0.0, 0.1), 0.75, 1.8) is None and spray_stretch(None, 0.3, 1.8) is None
    with pytest.raises(ValueError):
        spray_stretch((x_min, x_max), 0.3, 0.0)


def _brute_force_best(xs, v, arms, spray, settle, blocked) -> int:
    """The most leaves any assignment sprays, by enumerating every one (an arm or none per leaf), each arm's leaves
    in the row's order as early as they can be: entered its stretch, the rest-to-rest move from its last leaf
    (bang-bang or trapezoid), the settling, then past every jolt interval that would overlap it."""
    import itertools

    def move(distance, arm):
        bound = arm.speed + v
        if np.sqrt(distance * arm.accel) <= bound:
            return 2.0 * np.sqrt(distance / arm.accel)
        return distance / bound + bound / arm.accel

    best = 0
    order = np.argsort(xs)
    for choice in itertools.product(range(-1, len(arms)), repeat=len(xs)):
        last, ok = [None] * len(arms), True
        for i in order:
            a = choice[i]
            if a < 0:
                continue
            arm = arms[a]
            start = max((xs[i] - arm.x_max) / v, 0.0)
            if last[a] is not None:
                start = max(start, last[a][1] + spray + move(xs[i] - last[a][0], arm))
            start += settle
            while any(lo < start + spray and start < hi + settle for lo, hi in blocked.get((a, int(i)), [])):
                start = max(hi + settle for lo, hi in blocked[a, int(i)] if lo < start + spray and start < hi + settle)
            if start + spray > (xs[i] - arm.x_min) / v:
                ok = False
                break
            last[a] = (xs[i], start)
        if ok:
            best = max(best, sum(c >= 0 for c in choice))
    return best


def test_the_optimal_assignment_sprays_the_most_leaves_any_assignment_can():
    """On random rows of 7 leaves, two arms, with and without jolts spoiling some sprays: `optimal_assignment` finds
    as many leaves as the enumeration of every assignment, its own assignment is one of them (each leaf once), it
    never sprays fewer than the greedy rule, and on some of these rows more (a leaf the greedy rule gives to the
    arm a jolt will spoil it at)."""
    from spray_eval.kinematic_ceiling import jolt_free_start, optimal_assignment

    rng = np.random.default_rng(7)
    arms = arms_in_a_line(ArmAlongRow(-0.25, 0.25, 1.8, 0.6), 2, 0.42)
    beaten = 0
    for _ in range(30):
        xs = 0.3 + np.cumsum(rng.uniform(0.25, 0.6, size=7))
        v, settle = float(rng.uniform(0.35, 0.5)), float(rng.choice([0.0, 0.2]))
        blocked = {}
        for a in range(2):
            for i in range(7):
                if rng.random() < 0.3:  # a jolt during this leaf's pass through this arm's stretch
                    t0 = (xs[i] - arms[a].x_max) / v + rng.uniform(0.0, 1.0)
                    blocked[a, i] = [(t0, t0 + rng.uniform(0.1, 0.3))]

        def available(a, i, start, blocked=blocked, settle=settle):
            return jolt_free_start(start, 0.5, blocked.get((a, i), []), settle)

        for spoil in (None, available):
            best = optimal_assignment(xs, v, arms, 0.5, settle, spoil)
            assert len(best) == _brute_force_best(xs, v, arms, 0.5, settle, blocked if spoil else {})
            assert len({i for i, _ in best}) == len(best)  # each leaf at most once
            greedy = greedy_assignment(xs, v, arms, 0.5, settle, spoil)
            assert len(best) >= len(greedy)
            beaten += len(best) > len(greedy)
    assert beaten > 0


def _one_joint_line(accel: float, speed: float, r: float = 0.3):
    """A line whose one joint turns by x / r (a waist at r from the line, linearized): a constant accel and speed."""
    from spray_eval.kinematic_ceiling import LineCapacity

    xs = np.arange(-0.5, 0.5 + 1e-9, 0.002)
    ones = np.ones((xs.size, 1))
    return LineCapacity(xs, ones / r, 0.0 * ones, np.array([speed / r]), np.array([accel / r]))


def test_with_a_constant_capacity_the_joints_moves_are_the_rest_to_rest_moves():
    """A line the joints give a constant 1.8 m/s² and 0.6 m/s: every move is `rest_to_rest_time` in the leaves'
    frame (bang-bang, and the trapezoid once the relative speed V + v binds), wherever the spray ended, and the
    stretch is `spray_stretch`'s; a leaf met only past the rear end (a short move from a spray ending far back)
    has no move; the rear arm of two has the front arm's moves a pitch further back."""
    from spray_eval.kinematic_ceiling import MoveTimes

    v = 0.35
    line = _one_joint_line(1.8, 0.6)
    moves = MoveTimes(line, v)
    for x_from in (-0.3, -0.05, 0.1):
        for distance in (0.02, 0.1, 0.3, 0.7):
            assert moves(x_from, distance) == pytest.approx(rest_to_rest_time(distance, 1.8, 0.6 + v), abs=2e-3)
    assert rest_to_rest_time(0.7, 1.8, 0.95) > 2.0 * np.sqrt(0.7 / 1.8) + 0.01  # the trapezoid case is in there
    assert moves(0.0, 0.0) == 0.0
    assert line.stretch((-0.45, 0.45), v) == (-0.45, 0.45)  # the room is outside this window
    lo, hi = line.stretch((-0.5, 0.5), v)
    assert (lo, hi) == pytest.approx(spray_stretch((-0.5, 0.5), v, 1.8), abs=1e-3)
    # from a spray ending 20 mm from the rear end a leaf 5 mm ahead is met 37 mm further back (0.1 s), off the line
    assert moves(-0.48, 0.005) == np.inf and np.isfinite(moves(-0.40, 0.005))
    arm = ArmAlongRow(-0.4, 0.4, 1.8, 0.6, moves)
    front, rear = arms_in_a_line(arm, 2, gap=0.1)
    assert front.move_time(0.1, 0.3) == moves(0.1, 0.3)
    assert rear.move_time(0.1 - 0.9, 0.3) == pytest.approx(moves(0.1, 0.3))
    with pytest.raises(ValueError):
        MoveTimes(line, 0.0)


def test_the_line_capacity_is_the_joints_limits_by_finite_differences_of_the_inverse_kinematics():
    """`LineCapacity.bounds` on the arm against an independent reference: the nozzle moved along the line x(t) = x +
    u t + a t²/2, the joints there by the inverse kinematics and their velocities and accelerations by central
    differences in time. At a = hi and a = lo some joint is at its acceleration limit and none beyond; 0.1 m/s²
    further is beyond; at u = u_max some joint is at its speed limit. It varies along the row: weakest from rest at
    the line's ends, and more than the waist's constant 1.8 m/s² in its middle."""
    from spray_core.arm_model import QD_MAX, QDD_MAX, ArmModel
    from spray_core.robot import RobotGeometry
    from spray_eval.kinematic_ceiling import LineCapacity
    from spray_planner.arm_bridge import ArmOnRobot

    robot_arm = ArmOnRobot(ArmModel(), RobotGeometry.load().base_from_arm)
    y, z, yaw = -0.30, 0.225, 0.0
    line = LineCapacity.of_line(robot_arm, y, z, yaw, 0.05)
    h = 1e-3

    def joints(x, u, a):
        qs = [robot_arm.ik([x + u * t + 0.5 * a * t * t, y, z], yaw, check_limits=False) for t in (-h, 0.0, h)]
        qs = np.unwrap(np.array(qs), axis=0)
        return (qs[2] - qs[0]) / (2 * h), (qs[2] - 2 * qs[1] + qs[0]) / h**2

    for x in (line.x[0] + 0.02, -0.1, 0.0, 0.15, line.x[-1] - 0.02):
        for u in (0.0, -0.3, 0.4):
            lo, hi, u_max = (float(b) for b in line.bounds(x, u))
            for a in (lo, hi):
                _, qdd = joints(x, u, a)
                assert np.max(np.abs(qdd) / QDD_MAX) == pytest.approx(1.0, abs=0.02)
            for a in (lo - 0.1, hi + 0.1):
                assert np.max(np.abs(joints(x, u, a)[1]) / QDD_MAX) > 1.0
            qd, _ = joints(x, u_max, 0.0)
            assert np.max(np.abs(qd) / QD_MAX) == pytest.approx(1.0, abs=0.01)
    ends = [float(line.bounds(x, 0.0)[1]) for x in (line.x[0] + 0.01, line.x[-1] - 0.01)]
    middle = max(float(line.bounds(x, 0.0)[1]) for x in np.linspace(-0.15, 0.15, 13))
    assert max(ends) < 1.6 and middle > 2.0
    lo, hi, u_max = line.bounds(np.array([line.x[0] - 0.01, line.x[-1] + 0.01]), np.zeros(2))
    assert np.all(lo > hi) and np.all(u_max == 0.0)  # off the line: nowhere to go
