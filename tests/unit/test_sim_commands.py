"""spray_sim.commands (the command timing rules) and the realtime loop's scheduling (pacing.RenderLead,
pacing.next_action), on injected clocks and a stand-in simulation.

Run: scripts/run.sh python -m pytest tests/unit/test_sim_commands.py -q
"""

import math

import numpy as np
import pytest

from spray_core.arm_model import ACTIVE_JOINTS
from spray_core.errors import InvalidInputError
from spray_sim.commands import KEEP, CommandTiming, joint_velocities, percentile_ms
from spray_sim.pacing import RenderLead, next_action

PERIOD_NS, LATENCY_NS = 33_333_333, 10_000_000
WALL0 = 1_700_000_000_000_000_000


class FakeSim:
    """The two things CommandTiming.push uses of a Simulation: t_ns and push_command (the latency model)."""

    def __init__(self, t_ns=0):
        self.t_ns = t_ns
        self.pushed = []

    def push_command(self, stamp_ns, velocity, effective_ns=None, sent_ns=None, arm=0):
        if effective_ns is None:
            effective_ns = latency(stamp_ns)
        self.pushed.append((stamp_ns, list(velocity), effective_ns, sent_ns))
        return effective_ns


def latency(stamp_sim_ns):
    return stamp_sim_ns + PERIOD_NS + LATENCY_NS


class WallClock:
    def __init__(self, t=WALL0):
        self.t = t

    def __call__(self):
        return self.t


def test_joint_velocities_in_joint_order_or_why_not():
    names = list(reversed(ACTIVE_JOINTS))
    v = joint_velocities(names, [4.0, 3.0, 2.0, 1.0])
    assert v.tolist() == [1.0, 2.0, 3.0, 4.0]
    with pytest.raises(InvalidInputError, match="need 4 names and velocities .* got 3 names and 4 velocities"):
        joint_velocities(names[:3], [0.0] * 4)
    with pytest.raises(InvalidInputError, match="joint names .* are not"):
        joint_velocities(["waist", "waist", "elbow", "wrist_roll"], [0.0] * 4)
    with pytest.raises(InvalidInputError, match=r"non-finite velocities \[0.0, nan, 0.0, 0.0\]"):
        joint_velocities(ACTIVE_JOINTS, [0.0, math.nan, 0.0, 0.0])


def test_lockstep_stamps_are_sim_time_bounded_by_the_newest_published_event():
    timing = CommandTiming(True, 0.01, latency)
    assert timing.stamp_ns(123) == 123 and timing.sim_ns(123) == 123 and timing.now_sim_ns(55) == 55
    timing.published_ns = 1_000
    assert timing.check_command_stamp(1_000, 0) == 1_000
    with pytest.raises(InvalidInputError, match=r"stamp 0.000 s lies in the future \(latest valid 0.000 s\)"):
        timing.check_command_stamp(1_001, 0)
    timing.published_ns = -1  # nothing published yet: the latest valid stamp shows as 0
    with pytest.raises(InvalidInputError, match="latest valid 0.000 s"):
        timing.check_command_stamp(0, 0)
    with pytest.raises(InvalidInputError, match="lies in the future: it answers no frame"):
        timing.check_ack_stamp(0, 0)


def test_lockstep_commands_act_by_the_latency_model_and_late_is_after_the_present():
    timing = CommandTiming(True, 0.01, latency)
    timing.published_ns = 100_000_000
    sim = FakeSim(t_ns=100_000_000)
    assert timing.push(sim, np.zeros(4), 100_000_000, WALL0) is False
    assert sim.pushed[-1][2] == 100_000_000 + PERIOD_NS + LATENCY_NS
    sim.t_ns = 200_000_000  # the physics already passed the command's effective time
    assert timing.push(sim, np.zeros(4), 100_000_000, WALL0) is True
    with pytest.raises(InvalidInputError):
        timing.push(sim, np.zeros(4), 100_000_001, WALL0)
    assert len(sim.pushed) == 2  # a rejected command is not queued


def test_the_nozzle_acts_with_the_awaited_frames_latency_in_lockstep():
    timing = CommandTiming(True, 0.01, latency)
    assert timing.nozzle_effective_ns(None, 0) == -1  # no frame awaited yet: on the next update
    timing.awaiting_stamp = 500_000_000
    assert timing.nozzle_effective_ns(WALL0, 0) == latency(500_000_000)


def test_realtime_stamps_are_wall_time_bounded_by_the_present_plus_the_tolerance():
    wall = WallClock()
    timing = CommandTiming(False, 0.01, latency, wall_clock=wall)
    assert timing.wall_start_ns == WALL0
    wall.t = WALL0 + 2_000_000_000
    assert timing.now_sim_ns(0) == 2_000_000_000
    assert timing.stamp_ns(5) == WALL0 + 5 and timing.sim_ns(WALL0 + 5) == 5
    assert timing.stamp_bound_ns(0) == 2_010_000_000
    assert timing.check_command_stamp(WALL0 + 2_010_000_000, 0) == 2_010_000_000
    with pytest.raises(InvalidInputError, match="lies in the future"):
        timing.check_command_stamp(WALL0 + 2_010_000_001, 0)


def test_realtime_commands_act_on_arrival_judged_by_when_they_were_sent():
    wall = WallClock()
    timing = CommandTiming(False, 0.01, latency, wall_clock=wall)
    wall.t = WALL0 + 1_000_000_000
    sim = FakeSim(t_ns=900_000_000)
    frame = WALL0 + 900_000_000
    received, sent = WALL0 + 950_000_000, WALL0 + 949_000_000
    assert timing.push(sim, np.ones(4), frame, received, sent) is False
    assert sim.pushed[-1] == (900_000_000, [1.0] * 4, 950_000_000, 949_000_000)
    assert timing.receive_delays == [pytest.approx(0.001)]
    assert timing.command_ages == [pytest.approx(0.05)]  # exposure -> arrival of the first answer
    # a second answer to the same frame, arriving after the physics passed it: acts now, late; no new age
    sim.t_ns = 990_000_000
    assert timing.push(sim, np.ones(4), frame, WALL0 + 960_000_000, None) is True
    assert sim.pushed[-1] == (900_000_000, [1.0] * 4, 990_000_000, None)
    assert len(timing.command_ages) == 1 and len(timing.receive_delays) == 1
    # a sent time after the reception (clocks apart) is taken as the reception
    assert timing.realtime_command(frame + 2, WALL0 + 995_000_000, WALL0 + 996_000_000, 0)[1] == 995_000_000


def test_realtime_nozzle_acts_on_arrival_or_at_once():
    timing = CommandTiming(False, 0.01, latency, wall_clock=WallClock())
    timing.awaiting_stamp = 1  # no meaning in realtime
    assert timing.nozzle_effective_ns(WALL0 + 70, 50) == 70
    assert timing.nozzle_effective_ns(WALL0 + 30, 50) == 50  # the physics passed its arrival
    assert timing.nozzle_effective_ns(None, 50) == -1


def test_the_age_lists_stay_bounded():
    timing = CommandTiming(False, 0.01, latency, wall_clock=WallClock())
    for k in range(KEEP + 1):
        timing.realtime_command(WALL0 + k + 1, WALL0 + k + 2, WALL0 + k + 1, 0)
    assert len(timing.command_ages) == KEEP // 2 + 1 and len(timing.receive_delays) == KEEP // 2 + 1
    assert math.isnan(percentile_ms([], 50))
    assert percentile_ms([0.001, 0.003], 50) == pytest.approx(2.0)


def test_render_lead_follows_the_recent_renders():
    lead = RenderLead()
    assert lead.lead_ns == 8_000_000
    for _ in range(4):
        lead.record(3.0)
    assert lead.lead_ns == 8_000_000  # too few renders known
    lead.record(3.0)
    assert lead.lead_ns == 4_000_000  # p90 + 1 ms
    for _ in range(60):
        lead.record(40.0)
    assert lead.lead_ns == 15_000_000
    for _ in range(60):
        lead.record(0.1)
    assert lead.lead_ns == 2_000_000


def test_next_action_of_the_realtime_loop():
    ms = 1_000_000
    # the hand frame is due within the lead: render it ahead
    assert next_action(100 * ms, 101 * ms, 105 * ms, 8 * ms, ahead_due=True) == ("ahead", 0.0)
    # already rendered: sleep until the next event
    assert next_action(100 * ms, 101 * ms, 105 * ms, 8 * ms, ahead_due=False) == ("sleep", pytest.approx(0.001))
    # sleep until the frame is to be rendered, if that comes before the next event
    assert next_action(100 * ms, 120 * ms, 110 * ms, 8 * ms, True) == ("sleep", pytest.approx(0.002))
    # at most 50 ms at a time
    assert next_action(0, 500 * ms, 900 * ms, 8 * ms, True) == ("sleep", pytest.approx(0.05))
    # an event is due (or overdue): advance
    assert next_action(100 * ms, 100 * ms, 200 * ms, 8 * ms, True) == ("advance", 0.0)
    assert next_action(100 * ms, 90 * ms, 200 * ms, 8 * ms, False) == ("advance", 0.0)
    # the frame's own instant has come: not ahead any more, it is produced by the advance
    assert next_action(100 * ms, 100 * ms, 100 * ms, 8 * ms, True) == ("advance", 0.0)
