"""spray_sim.lockstep: the table of owed acknowledgements, the wait on an injected clock (no thread sleeps), the
recorder's dropout, the ack topics of the parameters, the CDR header stamp, the start-up decision.

Run: scripts/run.sh python -m pytest tests/unit/test_sim_lockstep.py -q
"""

import pytest
from geometry_msgs.msg import TwistStamped
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Image, JointState

from spray_core.errors import InvalidInputError
from spray_core.ros import topics
from spray_sim.lockstep import (
    RECORDER_MISSES,
    AckGate,
    StartupNeeds,
    ack_topics,
    cdr_header_stamp_ns,
    header_message_class,
    run_pipelined,
    startup_needs,
    startup_ready,
    startup_wanted,
    wait_until,
)

CMD = topics.ROOT.JOINT_VELOCITY_CMD
REC = "/recorder/progress"
CROPS = "/perception/crops"


class FakeClock:
    def __init__(self):
        self.t = 0.0
        self.waits: list[float] = []

    def __call__(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.waits.append(s)
        self.t += s


class FakeCondition:
    """A Condition whose wait() only advances the fake clock (and may run a hook: an ack arriving meanwhile)."""

    def __init__(self, clock: FakeClock, during_wait=None):
        self.clock = clock
        self.during_wait = during_wait
        self.notified = 0

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def notify_all(self):
        self.notified += 1

    def wait(self, timeout):
        self.clock.sleep(timeout)
        if self.during_wait is not None:
            self.during_wait()
        return False


def _gate(frame=(CMD,), scene=(), recorder="", during_wait=None):
    clock = FakeClock()
    gate = AckGate(
        frame, scene, control_topic=CMD, recorder_topic=recorder, clock=clock, cond=FakeCondition(clock, during_wait)
    )
    return gate, clock


# ------------------------------------------------------------------------------------------------ the table


def test_an_ack_of_an_older_frame_does_not_answer_a_newer_one():
    gate, _ = _gate()
    gate.ack(CMD, 100)
    assert gate.answered(100) and gate.answered(99)
    assert not gate.answered(101)
    assert gate.missing(101) == [CMD]


def test_acks_only_move_forward_and_duplicates_change_nothing():
    gate, _ = _gate()
    gate.ack(CMD, 200)
    gate.ack(CMD, 100)  # late, older: the mark stays
    gate.ack(CMD, 200)
    gate.ack(CMD, 200)
    assert gate.latest[CMD] == 200
    assert gate.answered(200)
    assert gate.cond.notified == 4  # every ack wakes the waiter


def test_an_unknown_topic_acknowledges_nothing():
    gate, _ = _gate()
    gate.ack("/other", 1_000)
    assert "/other" not in gate.latest
    assert not gate.answered(1) and gate.cond.notified == 0


def test_free_run_owes_nothing():
    gate, clock = _gate(frame=())
    assert gate.answered(10**12)
    assert gate.wait(10**12, 1.0)
    assert clock.t == 0.0


def test_scene_topics_owe_the_newest_published_scene_frame():
    gate, _ = _gate(scene=(CROPS,))
    gate.ack(CMD, 500)
    assert gate.answered(500)  # no scene frame published yet: nothing owed
    gate.require_scene(300)
    assert not gate.answered(500) and gate.missing(500) == [CROPS]
    gate.ack(CROPS, 299)
    assert not gate.answered(500)
    gate.ack(CROPS, 300)
    assert gate.answered(500)
    assert gate.topics == [CMD, CROPS]


# ------------------------------------------------------------------------------------------------- the wait


def test_wait_times_out_after_exactly_the_injected_time():
    gate, clock = _gate()
    assert gate.wait(100, 1.0) is False
    assert clock.t == pytest.approx(1.0, abs=1e-12)
    assert sum(clock.waits) == pytest.approx(1.0, abs=1e-12)
    assert max(clock.waits) <= gate.poll_s + 1e-12  # the stop request is looked at every poll_s


def test_wait_returns_at_once_when_answered():
    gate, clock = _gate()
    gate.ack(CMD, 100)
    assert gate.wait(100, 1.0) is True
    assert clock.waits == []


def test_wait_ends_when_the_ack_comes():
    acks = iter([None, None, 50, 100])  # an older frame's ack first: the wait goes on

    def arrive():
        stamp = next(acks)
        if stamp is not None:
            gate.ack(CMD, stamp)

    gate, clock = _gate(during_wait=arrive)
    assert gate.wait(100, 1.0) is True
    assert len(clock.waits) == 4
    assert clock.t == pytest.approx(4 * gate.poll_s)


def test_wait_ends_when_the_run_stops():
    gate, clock = _gate()
    assert gate.wait(100, 1.0, running=lambda: False) is False
    assert clock.waits == []
    calls = iter([True, True, False])
    assert gate.wait(100, 1.0, running=lambda: next(calls)) is False
    assert len(clock.waits) == 2


def test_a_dead_topic_is_named_and_the_control_chain_flagged():
    gate, _ = _gate(frame=(CMD, "/features"))
    gate.ack("/features", 100)
    assert not gate.wait(100, 0.2)
    t = gate.timed_out(100)
    assert t.missing == [CMD] and t.control and t.recorder_dropped == ""
    gate.ack(CMD, 200)
    t = gate.timed_out(200)
    assert t.missing == ["/features"] and not t.control


def test_a_silent_recorder_is_dropped_after_its_misses_in_a_row():
    gate, _ = _gate(frame=(CMD, REC), recorder=REC)
    gate.ack(CMD, 10**9)
    for k in range(1, RECORDER_MISSES):
        assert gate.timed_out(k).recorder_dropped == ""
        assert gate.recorder_misses == k
    t = gate.timed_out(RECORDER_MISSES)
    assert t.missing == [REC] and t.recorder_dropped == REC and not t.control
    assert gate.frame_topics == [CMD] and gate.recorder_topic == ""
    assert gate.answered(10**9)  # no longer owed
    assert gate.timed_out(10**9 + 1).recorder_dropped == ""


def test_a_timeout_the_recorder_answered_resets_its_count():
    gate, _ = _gate(frame=(CMD, REC), recorder=REC)
    gate.timed_out(1)
    gate.timed_out(2)
    assert gate.recorder_misses == 2
    gate.ack(REC, 3)
    gate.timed_out(3)  # the joint command missed, the recorder answered
    assert gate.recorder_misses == 0
    assert REC in gate.frame_topics


# --------------------------------------------------------------------------------------------- the pipeline


def _pipeline(frames, stop_after=None):
    """run_pipelined over `frames` hand frames (stamp k), logging the calls; `stop_after`: running() turns False
    once that many frames are published."""
    log, state = [], {"k": 0, "published": 0}

    def running():
        return stop_after is None or state["published"] < stop_after

    def finished():
        return "done" if state["k"] >= frames else None

    def compute():
        state["k"] += 1
        log.append(("compute", state["k"]))
        return state["k"] * 10, state["k"]

    def publish(t_ns, stamp):
        state["published"] += 1
        log.append(("publish", stamp))

    reason = run_pipelined(
        running,
        finished,
        compute,
        lambda s: log.append(("wait", s)),
        publish,
        lambda: log.append(("after", state["k"])),
    )
    return reason, log


def test_the_next_frame_is_computed_before_and_published_after_the_last_one_is_answered():
    reason, log = _pipeline(3)
    assert reason == "done"
    assert log == [
        ("compute", 1),
        ("publish", 1),
        ("after", 1),
        ("compute", 2),
        ("wait", 1),
        ("publish", 2),
        ("after", 2),
        ("compute", 3),
        ("wait", 2),
        ("publish", 3),
        ("after", 3),
        ("wait", 3),
    ]  # the last frame is answered too before the run ends


def test_a_stopped_pipeline_waits_for_nothing_more():
    reason, log = _pipeline(10, stop_after=2)
    assert reason is None
    assert log[-1] == ("after", 2) and ("wait", 2) not in log


def test_frames_without_a_hand_stamp_are_not_waited_for():
    log = []
    frames = iter([(10, None), (20, None)])
    assert (
        run_pipelined(
            lambda: True,
            lambda: None if log.count("publish") < 2 else "done",
            lambda: next(frames),
            lambda s: log.append("wait"),
            lambda t, s: log.append("publish"),
            lambda: None,
        )
        == "done"
    )
    assert log == ["publish", "publish"]  # free-run


# ----------------------------------------------------------------------------------------- the parameters


def test_ack_topics_of_the_parameters():
    assert ack_topics([CMD], [""]) == ([CMD], [], "")
    assert ack_topics([""], [CROPS], REC) == ([], [], "")  # free-run: nothing is acknowledged
    assert ack_topics(None, None) == ([], [], "")  # a YAML [] arrives unset
    assert ack_topics([CMD, ""], [CROPS], REC) == ([CMD, REC], [CROPS], REC)
    assert ack_topics([CMD, REC], [], REC) == ([CMD, REC], [], REC)  # no second entry
    assert ack_topics([CMD], [CROPS], scene_frames=False) == ([CMD], [], "")


# -------------------------------------------------------------------------------------------------- CDR


def test_cdr_header_stamp_of_serialized_messages():
    for msg in (TwistStamped(), JointState(), Image()):
        msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 345_678_901
        msg.header.frame_id = "x" * 7
        assert cdr_header_stamp_ns(serialize_message(msg)) == 12_345_678_901
    big_endian = b"\x00\x00\x00\x00" + (5).to_bytes(4, "big") + (7).to_bytes(4, "big")
    assert cdr_header_stamp_ns(big_endian) == 5_000_000_007
    with pytest.raises(ValueError):
        cdr_header_stamp_ns(b"\x00\x01\x00\x00\x01")


def test_only_types_that_start_with_a_header_can_acknowledge():
    assert header_message_class("sensor_msgs/msg/JointState") is JointState
    with pytest.raises(InvalidInputError, match="does not start with a std_msgs/Header"):
        header_message_class("std_msgs/msg/Bool")
    with pytest.raises(InvalidInputError, match="cannot import message type"):
        header_message_class("sensor_msgs/JointState")
    with pytest.raises(InvalidInputError):
        header_message_class("no_such_pkg_xyz/msg/Thing")
    with pytest.raises(InvalidInputError):
        header_message_class("sensor_msgs/msg/NoSuchType")


# ---------------------------------------------------------------------------------------------- start-up


class FakeGraph:
    def __init__(self, publishers=(), subscribers=None, matched=(), image=True):
        self.publishers = set(publishers)
        self.subscribers = subscribers or {}  # topic -> [node names]
        self.matched = set(matched)
        self.image = image

    def count_publishers(self, topic):
        return int(topic in self.publishers)

    def count_subscribers(self, topic):
        return len(self.subscribers.get(topic, []))

    def subscriber_nodes(self, topic):
        return self.subscribers.get(topic, [])

    def raw_ack_matched(self, topic):
        return topic in self.matched

    def image_subscribed(self):
        return self.image


def test_startup_waits_for_the_ack_publishers_and_an_image_subscriber():
    needs = StartupNeeds(acks=(CMD,), control_topic=CMD)
    assert startup_ready(needs, FakeGraph(publishers=[CMD]))
    assert not startup_ready(needs, FakeGraph())
    assert not startup_ready(needs, FakeGraph(publishers=[CMD], image=False))


def test_startup_waits_for_raw_ack_subscriptions_unless_their_type_is_bad():
    needs = StartupNeeds(acks=(CMD, CROPS), control_topic=CMD)
    graph = FakeGraph(publishers=[CMD, CROPS])
    assert not startup_ready(needs, graph)  # the raw subscription has not matched yet
    assert startup_ready(needs, graph, bad_acks={CROPS})
    graph.matched.add(CROPS)
    assert startup_ready(needs, graph)


def test_startup_waits_for_the_recorder_observers_and_links():
    needs = startup_needs(
        [CMD],
        False,
        ["/sim/truth/nozzle"],
        wait_for_recorder=True,
        recorder_node="rec",
        nodes=["evaluator", ""],
        links=["/perception/features", ""],
    )
    assert needs.recorded == (topics.CLOCK, topics.ROOT.HAND_IMAGE, topics.ROOT.HAND_INFO, topics.ROOT.JOINT_STATES)
    assert needs.observers == ("evaluator",) and needs.links == ("/perception/features",)
    assert needs.watched == needs.recorded + ("/sim/truth/nozzle",)
    recorded = {t: ["rec"] for t in needs.recorded}
    ready = dict(recorded, **{"/sim/truth/nozzle": ["evaluator"], "/perception/features": ["planner"]})
    graph = FakeGraph(publishers=[CMD, "/perception/features"], subscribers=ready)
    assert startup_ready(needs, graph)
    for missing in (topics.ROOT.JOINT_STATES, "/sim/truth/nozzle", "/perception/features"):
        subs = dict(ready)
        del subs[missing]
        assert not startup_ready(needs, FakeGraph(publishers=[CMD, "/perception/features"], subscribers=subs))
    with_scene = startup_needs([CMD], True, [])
    assert with_scene.recorded[-2:] == (topics.SCENE_IMAGE, topics.SCENE_INFO) and not with_scene.wait_for_recorder


def test_wait_until_polls_then_settles():
    clock = FakeClock()
    answers = iter([False, False, True])
    assert wait_until(lambda: next(answers), 10.0, clock=clock, sleep=clock.sleep)
    assert clock.waits == [0.05, 0.05, 0.2]


def test_wait_until_gives_up_after_the_timeout_or_a_stop():
    clock = FakeClock()
    assert not wait_until(lambda: False, 1.0, clock=clock, sleep=clock.sleep)
    assert clock.t == pytest.approx(1.0) and len(clock.waits) == 20
    clock = FakeClock()
    assert not wait_until(lambda: True, 1.0, running=lambda: False, clock=clock, sleep=clock.sleep)
    assert clock.waits == []


def test_free_run_waits_only_for_what_it_is_asked_and_never_for_an_image_subscriber():
    """Free-run (no ack topics): nothing asked, no wait at all; observer nodes asked, a wait for them alone (a short
    free run was over before a slow discovery had matched its observers)."""
    nothing = startup_needs([], False, [])
    assert not startup_wanted(nothing)
    observed = startup_needs([], False, [], nodes=["state_publisher", "probe"])
    assert startup_wanted(observed)
    seen = {topics.ROOT.JOINT_STATES: ["state_publisher", "probe"]}
    assert startup_ready(observed, FakeGraph(subscribers=seen, image=False))
    assert not startup_ready(observed, FakeGraph(subscribers={topics.ROOT.JOINT_STATES: ["probe"]}, image=False))
    # with ack topics the image subscriber is still awaited
    assert startup_wanted(startup_needs([CMD], False, []))
