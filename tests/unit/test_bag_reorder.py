"""spray_bag.reorder.ReorderBuffer: constructed arrival sequences, judged against a sort of the same messages.

- an executor's round-robin (each topic's own messages in order, the topics interleaved seconds apart) comes out
  exactly as a stable sort by log time, whatever the window, once drained;
- `complete(t)` releases everything up to t at once; the window bounds what is held (log time) and max_bytes
  (memory), whatever the arrival order;
- a message older than what was already released is late: released at once with its own time, counted, its
  lateness measured; nothing is lost or duplicated.

Run: scripts/run.sh python -m pytest tests/unit/test_bag_reorder.py -q
"""

import random

import pytest

from spray_bag.reorder import ReorderBuffer

S = 1_000_000_000


def round_robin(rates_hz: dict, seconds: float, lag: dict) -> list:
    """(topic, log time) in the order a lagging executor takes them: topic k's message received at t is taken at
    t + lag[k] (the executor works through that topic's backlog late), ties by topic order."""
    msgs = []
    for topic, rate in rates_hz.items():
        n = int(seconds * rate)
        msgs += [(i / rate * S + lag[topic] * S, topic, int(i / rate * S)) for i in range(n)]
    msgs.sort()
    return [(topic, t) for _, topic, t in msgs]


def push_all(buf: ReorderBuffer, arrivals, complete_every: int = 0) -> list:
    out = []
    for i, (topic, t) in enumerate(arrivals):
        out += buf.push(topic, t, (topic, t, i), size=10)
        if complete_every and i % complete_every == 0:
            # the executor's proof: everything with log time <= the oldest not yet taken, minus one, is in
            pending = [pt for _, pt in arrivals[i + 1 :]]
            if pending:
                out += buf.complete(min(pending) - 1)
    return out + buf.drain()


def test_round_robin_backlog_comes_out_sorted():
    arrivals = round_robin({"/joint_states": 200, "/hand": 30, "/scene": 10, "/clock": 100}, 20.0,
                           {"/joint_states": 3.0, "/hand": 0.0, "/scene": 0.5, "/clock": 1.0})  # fmt: skip
    log_times = [t for _, t in arrivals]
    assert any(b < a - 2 * S for a, b in zip(log_times, log_times[1:], strict=False))  # goes back by s
    buf = ReorderBuffer(window_ns=4 * S)
    out = push_all(buf, arrivals)
    assert [t for t, _, _ in out] == sorted(log_times)
    expected = sorted(range(len(arrivals)), key=lambda i: arrivals[i][1])  # stable sort: ties in arrival order
    assert [item[2] for _, _, item in out] == expected
    assert sum(buf.late.values()) == 0 and buf.max_late_ns == 0 and len(buf) == 0


def test_complete_releases_at_once_and_window_bounds_the_hold():
    buf = ReorderBuffer(window_ns=2 * S)
    assert buf.push("/a", 5 * S, "a5") == []
    assert buf.push("/b", 4 * S, "b4") == []
    assert buf.complete(int(4.5 * S)) == [(4 * S, "/b", "b4")]  # the proof: nothing <= 4.5 s is still to come
    assert buf.push("/a", 6 * S, "a6") == []
    assert buf.held_span_ns() == 1 * S
    # no proof comes (a busy executor): a message 2 s newer than the held ones pushes them out, in order
    out = buf.push("/a", 8 * S, "a8")
    assert out == [(5 * S, "/a", "a5"), (6 * S, "/a", "a6")]
    assert buf.drain() == [(8 * S, "/a", "a8")]


def test_late_message_is_written_counted_and_measured():
    buf = ReorderBuffer(window_ns=1 * S)
    out = buf.push("/a", 10 * S, "a10") + buf.push("/a", 12 * S, "a12")
    assert out == [(10 * S, "/a", "a10")]
    late = buf.push("/slow", int(9.25 * S), "slow")  # older than what was written: released at once
    assert late == [(int(9.25 * S), "/slow", "slow")]
    assert buf.late == {"/slow": 1} and buf.max_late_ns == int(0.75 * S)
    # equal to the last released time is in order, not late
    assert buf.push("/b", 10 * S, "b10") == [(10 * S, "/b", "b10")] and buf.late == {"/slow": 1}
    assert buf.drain() == [(12 * S, "/a", "a12")]


def test_window_zero_is_arrival_order():
    buf = ReorderBuffer(window_ns=0)
    out = push_all(buf, [("/a", 3), ("/a", 1), ("/a", 2), ("/a", 5)])
    assert [t for t, _, _ in out] == [3, 1, 2, 5]
    assert buf.late == {"/a": 2} and buf.max_late_ns == 2


def test_max_bytes_bounds_memory():
    buf = ReorderBuffer(window_ns=100 * S, max_bytes=35)
    out = []
    for i in range(10):
        out += buf.push("/img", i * S, i, size=10)
        assert buf.bytes <= 35 and len(buf) <= 3
    assert [item for _, _, item in out + buf.drain()] == list(range(10))


@pytest.mark.parametrize("seed", range(5))
def test_random_disorder_within_the_window_comes_out_sorted(seed):
    """Random transport delays of up to 0.9 s, window 1 s (no complete() proofs): exactly sorted, none late."""
    rng = random.Random(seed)
    sent = [(f"/t{rng.randrange(4)}", int(i * 0.01 * S)) for i in range(2000)]
    arrivals = sorted(sent, key=lambda m: m[1] + rng.uniform(0, 0.9) * S)
    buf = ReorderBuffer(window_ns=1 * S)
    out = push_all(buf, arrivals)
    assert [t for t, _, _ in out] == sorted(t for _, t in sent)
    assert not buf.late


@pytest.mark.parametrize("seed", range(5))
def test_random_disorder_beyond_the_window_loses_nothing(seed):
    """Delays of up to 1.5 s, window 1 s, with proofs: every message comes out once; the ones that go back in
    time are exactly the counted late ones, by no more than the measured worst lateness."""
    rng = random.Random(seed)
    sent = [(f"/t{rng.randrange(4)}", int(i * 0.01 * S)) for i in range(2000)]
    arrivals = sorted(sent, key=lambda m: m[1] + rng.uniform(0, 1.5) * S)
    buf = ReorderBuffer(window_ns=1 * S)
    out = push_all(buf, arrivals, complete_every=50)
    assert sorted(item[2] for _, _, item in out) == list(range(len(arrivals)))
    newest, backwards = -1, 0
    for t, _, _ in out:
        if t < newest:
            backwards += 1
            assert newest - t <= buf.max_late_ns <= int(0.5 * S)
        newest = max(newest, t)
    assert backwards == sum(buf.late.values()) > 0


def test_negative_window_refused():
    with pytest.raises(ValueError, match="reorder window must be >= 0"):
        ReorderBuffer(window_ns=-1)
