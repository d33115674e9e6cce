"""spray_eval.latency: stamp matching, missing stages, percentiles, control periods and /proc/<pid>/stat parsing,
on synthetic receive times whose answers are known by construction.

Run: scripts/run.sh python -m pytest tests/unit/test_latency_stats.py -q
"""

import os
import threading

import numpy as np
import pytest

from spray_eval.latency import (
    STAGES,
    StageRecorder,
    control_periods,
    cpu_seconds,
    cpu_use,
    format_report,
    latency_report,
    parse_proc_stat,
    percentile_summary,
    stage_durations,
)

PERIOD_NS = 33_333_333
MS = 1_000_000


def synthetic(n=100, seed=0):
    """n frames stamped k*period with known per-stage delays (ns); returns (recorder, delays per stage)."""
    rng = np.random.default_rng(seed)
    rec = StageRecorder()
    delays = {st: rng.integers(1 * MS, 4 * MS, n) for st in ("published", "image", "features", "twist", "command")}
    stamps = [1_000_000_000_000 + k * PERIOD_NS for k in range(n)]
    events = []
    for k, s in enumerate(stamps):
        t = s
        for st in ("published", "image", "features", "twist", "command"):
            t += int(delays[st][k])
            events.append((st, s, t))
    rng.shuffle(events)  # the probe's callbacks come in any order: matching is by stamp only
    for st, s, t in events:
        rec.note(st, s, t)
    return rec, delays, stamps


def test_stamp_matching_gives_each_stage_its_own_delay_whatever_the_arrival_order():
    rec, d, stamps = synthetic()
    dur = stage_durations(rec.frames())
    np.testing.assert_allclose(dur["stamp->published"], d["published"] * 1e-9)
    np.testing.assert_allclose(dur["published->image"], d["image"] * 1e-9)
    np.testing.assert_allclose(dur["image->features"], d["features"] * 1e-9)
    np.testing.assert_allclose(dur["features->twist"], d["twist"] * 1e-9)
    np.testing.assert_allclose(dur["twist->command"], d["command"] * 1e-9)
    total = sum(d[st] for st in ("published", "image", "features", "twist", "command"))
    np.testing.assert_allclose(dur["end_to_end"], total * 1e-9)
    np.testing.assert_allclose(dur["published->command"], (total - d["published"]) * 1e-9)


def test_first_receive_of_a_stage_wins_and_repeats_are_counted():
    rec = StageRecorder()
    rec.note("image", 10, 12)
    rec.note("command", 10, 20)
    rec.note("command", 10, 30)  # the driver's timer re-publishes the last stamp
    rec.note("command", 10, 40)
    assert rec.frames()[10] == {"image": 12, "command": 20}
    assert rec.repeats["command"] == 2 and rec.repeats["image"] == 0
    with pytest.raises(ValueError, match="unknown stage"):
        rec.note("planner", 10, 50)


def test_recorder_is_thread_safe():
    rec = StageRecorder()

    def feed(stage):
        for k in range(2000):
            rec.note(stage, k, k + 1)

    threads = [threading.Thread(target=feed, args=(st,)) for st in STAGES]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    frames = rec.frames()
    assert len(frames) == 2000 and all(len(f) == len(STAGES) for f in frames.values())


def test_missing_stages_unanswered_frames_and_stamps_without_image():
    rec, _, stamps = synthetic(n=50)
    frames = rec.frames()
    del frames[stamps[3]]["command"]  # unanswered (features and twist came)
    for st in ("features", "twist", "command"):
        del frames[stamps[7]][st]  # unanswered, stopped at the extractor
    del frames[stamps[11]]["features"]  # the probe lost the features but the command came
    del frames[stamps[13]]["image"]  # the probe lost the image: seen downstream only
    del frames[stamps[13]]["published"]
    r = latency_report(frames, PERIOD_NS * 1e-9)
    assert r.images == 49
    assert r.unanswered == 2
    assert r.without_image == 1
    assert r.missing_stage == {"features": 1, "twist": 0}
    assert r.intervals["image->features"]["n"] == 47  # 50 - (7: none, 11: none, 13: no image)
    assert r.intervals["features->twist"]["n"] == 48  # 7 has none, 11 has no features
    assert r.intervals["end_to_end"]["n"] == 48  # stamp -> command: 3 and 7 unanswered
    assert "2 without a joint command" in format_report("x", r)


def test_percentiles_against_numpy_and_empty_input():
    v = np.linspace(0.001, 0.100, 100)  # 1..100 ms
    s = percentile_summary(v)
    assert s["n"] == 100
    assert s["median_ms"] == pytest.approx(50.5)
    assert s["p99_ms"] == pytest.approx(np.percentile(v, 99) * 1e3) and 99.0 < s["p99_ms"] < 100.0
    assert s["max_ms"] == pytest.approx(100.0)
    e = percentile_summary([])
    assert e["n"] == 0 and np.isnan(e["median_ms"]) and np.isnan(e["p99_ms"])


def test_control_period_uses_only_consecutive_answered_images():
    frames = {}
    cmd = {0: 5, 1: 40, 2: 72, 4: 140, 5: 172}  # frame index -> command receive (ms); frame 3 unanswered
    for k in range(6):
        s = k * PERIOD_NS
        frames[s] = {"image": s + MS}
        if k in cmd:
            frames[s]["command"] = cmd[k] * MS
    periods = control_periods(frames, PERIOD_NS * 1e-9)
    # pairs (0,1), (1,2), (4,5); (2,4) spans two periods and is left out
    np.testing.assert_allclose(periods, [0.035, 0.032, 0.032])


def test_proc_stat_parsing_and_cpu_use():
    # a command name with a space and a parenthesis; utime = 1234, stime = 56 (fields 14 and 15)
    text = "4242 (my (odd) prog) S 1 4242 4242 0 -1 4194304 100 0 0 0 1234 56 0 0 20 0 3 0 100 1000 200"
    assert parse_proc_stat(text) == (1234, 56)
    own = cpu_seconds(os.getpid())
    x = 0.0
    for k in range(300_000):  # burn a little CPU
        x += k * 0.5
    assert cpu_seconds(os.getpid()) >= own
    use = cpu_use({"a": 1.0, "b": 2.0, "gone": 1.0}, {"a": 1.5, "b": 2.0}, wall_s=2.0)
    assert use == {"a": 0.25, "b": 0.0}
    with pytest.raises(ValueError):
        cpu_use({}, {}, 0.0)
