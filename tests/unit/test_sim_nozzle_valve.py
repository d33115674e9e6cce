"""The simulated nozzle's deadman (spray_sim.nozzle.NozzleValve): commands act at their effective time, and an
open valve closes by itself once no command took effect for the timeout."""

import pytest

from spray_core.errors import InvalidInputError
from spray_sim.nozzle import NozzleValve

MS = 1_000_000


def test_commands_act_at_their_effective_time():
    valve = NozzleValve(timeout=0.1)
    valve.command(True, effective_ns=50 * MS)
    assert not valve.update(49 * MS)
    assert valve.update(50 * MS)
    valve.command(False, effective_ns=60 * MS)
    assert valve.update(59 * MS) and not valve.update(60 * MS)
    assert valve.deadman_closures == 0


def test_a_refreshed_open_command_keeps_the_valve_open():
    valve = NozzleValve(timeout=0.1)
    for k in range(30):  # an open command every 33 ms for 1 s
        valve.command(True, effective_ns=k * 33 * MS)
        assert valve.update(k * 33 * MS + 20 * MS)
    assert valve.deadman_closures == 0


def test_an_open_valve_without_commands_closes_after_the_timeout():
    valve = NozzleValve(timeout=0.1)
    valve.command(True, effective_ns=0)
    assert valve.update(100 * MS)  # exactly the timeout: still open
    assert not valve.update(101 * MS)
    assert valve.deadman_closures == 1
    assert not valve.update(500 * MS) and valve.deadman_closures == 1  # closed stays closed, counted once
    valve.command(True, effective_ns=600 * MS)  # a planner back at work opens it again
    assert valve.update(600 * MS)


def test_realtime_commands_act_on_the_next_update():
    valve = NozzleValve(timeout=0.05)
    valve.command(True)
    assert valve.update(1000 * MS)
    assert valve.update(1040 * MS) and not valve.update(1051 * MS)


def test_a_closed_valve_never_counts_a_deadman_closure():
    valve = NozzleValve(timeout=0.05)
    valve.command(False, effective_ns=0)
    assert not valve.update(10_000 * MS)
    assert valve.deadman_closures == 0


@pytest.mark.parametrize("timeout", [0.0, -1.0, float("nan")])
def test_bad_timeout(timeout):
    with pytest.raises(InvalidInputError):
        NozzleValve(timeout)


def test_the_default_deadman_is_50_ms_and_its_closure_is_logged_at_the_deadline():
    valve = NozzleValve()
    assert valve.timeout_ns == 50 * MS
    valve.command(True, effective_ns=10 * MS)
    for t in range(0, 100, 8):  # the simulator's updates come at its events (joint states every 8 ms)
        valve.update(t * MS)
    # each change says when the last command before it took effect: the deadman 50 ms after the opening
    assert valve.changes == [(10 * MS, True, "command", None), (60 * MS, False, "deadman", 10 * MS)]


def test_close_now_closes_and_drops_queued_opens():
    valve = NozzleValve()
    valve.command(True, effective_ns=0)
    assert valve.update(5 * MS)
    valve.command(True, effective_ns=20 * MS)
    valve.close_now(6 * MS)
    assert not valve.update(30 * MS)
    assert valve.changes[-1] == (6 * MS, False, "halt", 0)
