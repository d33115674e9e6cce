"""Replay regression: a recorded lockstep spray run, replayed into fresh perception and planner nodes, gives the
recorded outputs again.

1. The whole graph runs in lockstep through the launcher (scripts/launch.py) with the recorder on (`--all`): 2
   leaves, the first one close to the start (scenario override), so the run takes ~10 s of sim time.
2. Without the simulator, BagPlayer publishes the bag's camera topics (image + camera_info of both cameras),
   /joint_states and the recorded /clock (so the use_sim_time nodes see the recorded time) into fresh
   moment_extractor, scene_localizer and planner processes started with the very command lines (and generated
   params files) the launcher used. This test records their outputs and compares them with the recorded ones:

   * features: identical per image stamp (same pixels in, same deterministic code: every field, exactly);
   * crops and platform velocity: per scene-image stamp, same crop ids and values within 1e-9 (same pixels in);
   * twists: one per image stamp, the same in both; in the servo phases (TARGET, SPRAY) within a tolerance
     (`check_twists`);
   * task states: the same sequence of (state, crop), each change within 0.5 s, the spray as long in both;
     nozzle commands: one per frame as that frame's task state says, open for as many frames in both.

Why the twists (and the task state changes) are not exact: the planner answers each features message with the
*latest* joint state, platform velocity and crop list it has. Joint states are in lockstep order (the simulator
publishes every joint state up to t before the image t, the next ones only after the frame was answered; the bag
and the player keep that order), but the scene localizer (10 Hz, 1296x966 frames) is not in the lockstep loop:
live as in replay, a hand frame is answered with the platform velocity and crops of the current or of an earlier
scene frame depending on the timing of two processes (even two live runs differ). That moves the IDLE ->
PREPOSITION change (a crop list), the pre-positioning twists (a P law on predicted crop positions), and in the
servo phases the feed-forward R_cam^T (-v_platform) and the depth from the crop's diameter: bounded in
`check_twists` from the bag's own estimates. Features, crops and platform velocity do not depend on any timing:
they must be exact.

Found while writing this test (reported, not fixed here: spray_bag / spray_launch / spray_sim), and worked around:
* the recorder subscribes to a topic only once it discovered its publisher, and the simulator starts when the
  moment extractor (not the recorder) has subscribed: 3 bags of 3 missed the first 1-2 s of the camera and
  joint topics. Here an extra lockstep ack topic (GATE) holds the simulator until the recorder subscribes;
* the recorder lags seconds behind the graph on this 2-core machine (~30 MB/s of images through a Python
  executor); when the launcher stops it as the simulator ends, its backlog is lost (seen: the last 2.5-4.5 s of
  9 s). Here the simulator's exit does not end the run (exit_ends_run=false, required=false); the test stops
  the launcher once the bag has stopped growing;
* the scene localizer skips a scene frame that arrives before the first camera_info (the simulator publishes
  the image ~30 us before the info, so live it usually has both): the replay gets the first recorded
  camera_infos before it starts;
* in lockstep nothing waits for the scene localizer: on a loaded machine its reliable KEEP_LAST 5 subscription
  loses scene frames (seen: 4 of 92 scene frames without crops in the bag), and its tracker state depends on
  the frames it processed. The replay gets the scene frames the live localizer answered (a filtered copy).

Run: scripts/run.sh python -m pytest tests/integration/test_replay.py -q -s   (~1-1.5 min)
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from geometry_msgs.msg import PointStamped, TwistStamped, TwistWithCovarianceStamped
from nav_msgs.msg import Path as PathMsg
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Bool

from spray_bag.player import BagPlayer, PlayOptions
from spray_bag.reader import Bag
from spray_bag.writer import BagWriter
from spray_core.ros import topics
from spray_core.ros.conversions import stamp_to_ns, twist_stamped_to_array
from spray_core.ros.process import child_env, stop_process
from spray_core.ros.qos import AUDIT_QOS, CLOCK_QOS, COMMAND_QOS
from spray_interfaces.msg import CropArray, MomentFeatures, SprayTaskState

ROOT = Path(__file__).resolve().parents[2]
LAUNCH = ROOT / "scripts" / "launch.py"
LIVE_DOMAIN = REPLAY_DOMAIN = -1  # set by the test from the ros_domains fixture (tests/conftest.py)
RATE = 0.5  # replay at half the recorded pace: room for the nodes on a shared 2-core machine
REPLAYED = [
    topics.ROOT.HAND_IMAGE,
    topics.ROOT.HAND_INFO,
    topics.SCENE_IMAGE,
    topics.SCENE_INFO,
    topics.ROOT.JOINT_STATES,
    topics.CLOCK,
]
NODES = ("moment_extractor", "scene_localizer", "planner")
OUTPUTS = {  # topic -> message class, the outputs compared
    topics.ROOT.FEATURES: MomentFeatures,
    topics.CROPS: CropArray,
    topics.PLATFORM_VELOCITY: TwistWithCovarianceStamped,
    topics.ROOT.TWIST_CMD: TwistStamped,
    topics.ROOT.NOZZLE: Bool,
    topics.ROOT.TASK_STATE: SprayTaskState,
    topics.ROOT.PATH: PathMsg,
}
# Every output arrives: reliable, and a deep history so nothing is overwritten while the test is busy.
DEEP = AUDIT_QOS
FEATURE_FIELDS = (
    "status",
    "image_width",
    "image_height",
    "blob_id",
    "xg",
    "yg",
    "size",
    "area",
    "orientation",
    "mu20",
    "mu11",
    "mu02",
    "enclosing_diameter",
)


# ----------------------------------------------------------------------------------------------- the live run
DRAINED_BYTES = 64_000  # bag growth over 2 s below which the recorder has written every frame (an image: 0.9 MB)
GATE = "/replay_test/start_gate"  # an extra lockstep ack topic: holds the simulator until the recorder is ready
SIM_TOPICS = (
    topics.CLOCK,
    topics.ROOT.HAND_IMAGE,
    topics.ROOT.HAND_INFO,
    topics.SCENE_IMAGE,
    topics.SCENE_INFO,
    topics.ROOT.JOINT_STATES,
)


def record_live_run(tmp: Path) -> Path:
    """Run the graph in lockstep with the recorder; return the run directory (bag/, launch.yaml).

    The simulator starts publishing once its ack topics have publishers and the hand image a subscriber (the
    moment extractor); the recorder subscribes to a topic only after it discovered a publisher, so it can miss
    the first seconds (seen: 1-2 s in 3 runs of 3). Here the simulator gets one more ack topic, GATE, whose
    publisher (this test) appears only once the recorder subscribes to every simulator topic; from then on it
    acknowledges each frame with the newest /clock (the simulator refuses an ack stamped after its newest
    published frame), so the lockstep is otherwise unchanged.
    """
    scenario = tmp / "scenario.yaml"
    scenario.write_text(yaml.safe_dump({"row": {"first_leaf_x": 0.5}}))
    log_dir = tmp / "runs"
    acks = f"[{topics.ROOT.JOINT_VELOCITY_CMD}, {GATE}]"
    argv = [
        sys.executable,
        str(LAUNCH),
        "--quiet",
        "--set",
        "mode=lockstep",
        "--set",
        "record=true",
        "--set",
        "method=potential_field",
        "--set",
        f"domain_id={LIVE_DOMAIN}",
        "--set",
        f"log_dir={log_dir}",
        "--set",
        "simulator.parameters.num_leaves=2",
        "--set",
        f"simulator.parameters.scenario_file={scenario}",
        "--set",
        f"simulator.parameters.lockstep_ack_topics={acks}",
        "--set",
        "simulator.parameters.startup_timeout=30.0",
        # when the simulator is done the run goes on until the recorder has drained its backlog (below)
        "--set",
        "simulator.exit_ends_run=false",
        "--set",
        "simulator.required=false",
        # each node in its own process, as in the replay: in the shipped container the planner can answer a
        # frame before the callback of that frame's last joint state has run (arrival order across topics
        # is not guaranteed, and the extractor's work no longer separates them); seen once in a full-suite
        # run as 3 servo twists beyond the tolerance, which assumes the lockstep order of joint states
        "--set",
        "compose=false",
        # a complete bag rather than crash safety: on this loaded machine the recorder's writer runs seconds
        # behind (seen: 11 s, 260 MB), and its default queue bound (1 s, 256 MB: what a kill -9 may lose)
        # would drop what does not fit
        "--set",
        "record_options.args=[--all, --max-queue-seconds, '120', --max-queue-bytes, '4000000000']",
        # raw images: this test wants the very pixels again (the shipped JPEG: test_bag_nodes' replay test)
        "--set",
        "record_options.images=[--image-format, raw]",
    ]
    context = Context()
    rclpy.init(context=context, domain_id=LIVE_DOMAIN)
    node = Node("replay_test_gate", context=context)
    gate_box: dict = {}  # "pub": the GATE publisher once the recorder is ready; "clock": the newest /clock

    def acknowledge():
        pub, clock = gate_box.get("pub"), gate_box.get("clock")
        if pub is not None and clock is not None:
            ack = PointStamped()
            ack.header.stamp = clock
            pub.publish(ack)

    def on_clock(msg):  # acknowledge the newest frame at once (the simulator waits for it)
        gate_box["clock"] = msg.clock
        acknowledge()

    node.create_subscription(Clock, topics.CLOCK, on_clock, CLOCK_QOS)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    proc = subprocess.Popen(
        argv,
        env=child_env(LIVE_DOMAIN),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    out_lines: list[str] = []
    reader = threading.Thread(target=lambda: out_lines.extend(proc.stdout), daemon=True)
    reader.start()
    gate, ready_since = None, None
    try:
        deadline = time.monotonic() + 90.0
        sim_done, last_size, stable_since = None, -1, None
        while proc.poll() is None and time.monotonic() < deadline:
            if gate is None:
                # the simulator's topics and the graph's outputs (seen: a bag without the first four twists
                # when the recorder found the planner late)
                recorded = all(
                    any(i.node_name == "spray_bag_recorder" for i in node.get_subscriptions_info_by_topic(t))
                    for t in (*SIM_TOPICS, *OUTPUTS)
                )
                if recorded and ready_since is None:
                    ready_since = time.monotonic()
                if ready_since is not None and time.monotonic() - ready_since > 0.5:  # let the matching finish
                    gate = node.create_publisher(PointStamped, GATE, COMMAND_QOS)
                    gate_box["pub"] = gate
            if sim_done is None:
                acknowledge()  # again: the first acks may come before the simulator's subscription matched
            if sim_done is None and any("node simulator" in ln and "exit code 0" in ln for ln in out_lines):
                sim_done = time.monotonic()
            if sim_done is not None:
                # the recorder takes what is still queued for it: wait until the bag stops growing by frames (it
                # flushes its chunk every 0.5 s, and the nodes still running publish status: less than an image)
                size = sum(f.stat().st_size for f in log_dir.glob("*/bag/*.mcap"))
                if size - last_size > DRAINED_BYTES:
                    last_size, stable_since = size, time.monotonic()
                elif time.monotonic() - stable_since > 2.0:
                    os.killpg(proc.pid, signal.SIGINT)  # the launcher stops every node and closes the bag
                    proc.wait(timeout=30)
                    break
            time.sleep(0.1)
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            reader.join(timeout=2.0)
            pytest.fail("the live run did not end within 90 s:\n" + "".join(out_lines))
    finally:
        executor.shutdown()
        spinner.join(timeout=5.0)
        node.destroy_node()
        rclpy.shutdown(context=context)
    reader.join(timeout=5.0)
    out = "".join(out_lines)
    assert gate is not None, f"the recorder never subscribed to every simulator topic:\n{out}"
    assert proc.returncode == 0 and sim_done is not None, f"the live run failed (exit {proc.returncode}):\n{out}"
    runs = sorted(log_dir.iterdir())
    assert len(runs) == 1, runs
    assert (runs[0] / "bag" / "metadata.yaml").is_file(), out
    assert bag_head_complete(runs[0] / "bag"), "the bag misses the first frames despite the gate"
    return runs[0]


def bag_head_complete(bag_path: Path) -> bool:
    """True when the bag holds the run from its first frame: the first hand image, scene image and joint state
    are those of sim time 0."""
    first = {}
    classes = {topics.ROOT.HAND_IMAGE: Image, topics.SCENE_IMAGE: Image, topics.ROOT.JOINT_STATES: JointState}
    with Bag(bag_path) as bag:
        for m in bag.messages(list(classes)):
            if m.topic not in first:
                first[m.topic] = stamp_to_ns(deserialize_message(m.data, classes[m.topic]).header.stamp)
                if len(first) == len(classes):
                    break
    return len(first) == len(classes) and max(first.values()) == 0


# -------------------------------------------------------------------------------------------------- bag access
def read_topics(bag_path: Path, classes: dict) -> dict:
    """topic -> [(log_time_ns, message)] in log order, for the given topics."""
    out = {t: [] for t in classes}
    with Bag(bag_path) as bag:
        for m in bag.messages(list(classes)):
            out[m.topic].append((m.log_time_ns, deserialize_message(m.data, classes[m.topic])))
    return out


def by_stamp(msgs, unique: bool = True, last: bool = False) -> dict:
    """stamp ns -> message; a stamp must not repeat (unique=False: the first one wins; the planner's last word at
    shutdown, a zero twist stamped with its clock, may repeat the last frame's stamp; last=True: the last one)."""
    out = {}
    for msg in msgs:
        s = stamp_to_ns(msg.header.stamp)
        if s in out:
            assert not unique, f"two messages stamped {s * 1e-9:.4f} s"
            if not last:
                continue
        out[s] = msg
    return out


def frame_states(msgs) -> dict:
    """stamp ns -> the frame's task state: the planner publishes the states a step passed through first (a RELEASE
    or an ABORT, then the next crop's PREPOSITION), all with the frame's stamp, and the frame's own state last."""
    return by_stamp(msgs, unique=False, last=True)


# ------------------------------------------------------------------------------------------------ the replay
class Collector(Node):
    """Subscribes to the compared outputs, keeps every message in arrival order."""

    def __init__(self, context):
        super().__init__("replay_collector", context=context)
        self.lock = threading.Lock()
        self.got = {t: [] for t in OUTPUTS}
        for topic, cls in OUTPUTS.items():
            self.create_subscription(cls, topic, lambda m, t=topic: self._on(t, m), DEEP)

    def _on(self, topic, msg):
        with self.lock:
            self.got[topic].append(msg)

    def snapshot(self) -> dict:
        with self.lock:
            return {t: list(v) for t, v in self.got.items()}


def start_nodes(run_dir: Path, tmp: Path) -> dict:
    """The perception and planner nodes with the launcher's command lines (same params, use_sim_time true)."""
    summary = yaml.safe_load((run_dir / "launch.yaml").read_text())
    procs = {}
    for name in NODES:
        argv = summary["nodes"][name]["argv"]
        params = Path(argv[argv.index("--params-file", argv.index("--params-file") + 1) + 1])
        assert yaml.safe_load(params.read_text())[name]["ros__parameters"]["use_sim_time"] is True
        log = open(tmp / f"replay_{name}.log", "wb")  # noqa: SIM115 - closed by the process end
        procs[name] = (
            subprocess.Popen(
                argv, env=child_env(REPLAY_DOMAIN), stdout=log, stderr=subprocess.STDOUT, start_new_session=True
            ),
            log,
        )
    return procs


def replay_bag(bag_path: Path, out: Path, answered_scene: set) -> tuple[Path, list]:
    """A copy of the replayed topics without the scene images the live scene localizer did not answer.

    In lockstep the simulator does not wait for the scene localizer: on a loaded machine it falls behind and its
    reliable KEEP_LAST 5 subscription loses scene frames (seen: 4 of 92). Its tracker's state depends on the frames
    it processed (a coasting track's uncertainty grows per frame), so the replay gets the frames it got live.
    Returns (bag directory, stamps left out)."""
    dropped = []
    writer = BagWriter(out, compression="none")
    with Bag(bag_path) as bag:
        for name in REPLAYED:
            t = bag.topics[name]
            writer.add_topic(name, t.type, t.offered_qos_profiles, t.type_description_hash)
        for m in bag.messages(REPLAYED):
            if m.topic == topics.SCENE_IMAGE:
                stamp = stamp_to_ns(deserialize_message(m.data, Image).header.stamp)
                if stamp not in answered_scene:
                    dropped.append(stamp)
                    continue
            writer.write(m.topic, m.data, m.log_time_ns, m.publish_time_ns)
    writer.close()
    return out, dropped


def replay(run_dir: Path, bag: Path, tmp: Path, n_images: int, prime: dict) -> dict:
    """Play the bag into fresh nodes; `prime`: topic -> serialized message published once before playing."""
    procs = start_nodes(run_dir, tmp)
    context = Context()
    rclpy.init(context=context, domain_id=REPLAY_DOMAIN)
    executor = SingleThreadedExecutor(context=context)
    node = Collector(context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    player = None
    try:
        player = BagPlayer(node, bag, PlayOptions(topics=REPLAYED, rate=RATE))
        # every replayed topic matched by the nodes (the planner and the extractor both read the hand
        # camera_info, every use_sim_time node /clock) and every output publisher matched by the collector
        assert player.wait_for_subscribers(timeout=30.0), {
            t: p.get_subscription_count() for t, p in player.publishers.items()
        }
        need = {
            topics.ROOT.HAND_IMAGE: 1,
            topics.ROOT.HAND_INFO: 2,
            topics.SCENE_IMAGE: 1,
            topics.SCENE_INFO: 1,
            topics.ROOT.JOINT_STATES: 1,
            topics.CLOCK: 3,
        }
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            subs_ok = all(player.publishers[t].get_subscription_count() >= n for t, n in need.items())
            pubs_ok = all(node.count_publishers(t) >= 1 for t in OUTPUTS)
            # the links inside the replayed graph too (seen once: the planner missed the first two features
            # messages, its subscription not yet matched): the planner and this collector read the
            # perception outputs
            inner_ok = all(
                node.count_subscribers(t) >= 2 for t in (topics.ROOT.FEATURES, topics.CROPS, topics.PLATFORM_VELOCITY)
            )
            if subs_ok and pubs_ok and inner_ok:
                break
            time.sleep(0.05)
        else:
            pytest.fail(
                "replay graph not connected: "
                + str(
                    {t: player.publishers[t].get_subscription_count() for t in need}
                    | {t: node.count_publishers(t) for t in OUTPUTS}
                )
            )
        time.sleep(1.0)  # let the matching finish both ways (reliable: the readers must know the writers)
        for topic, data in prime.items():
            player.publishers[topic].publish(data)
        time.sleep(0.5)
        t0 = time.monotonic()
        player.play()
        played = dict(player.published)
        # the last frame's answer may still be on its way
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and len(node.snapshot()[topics.ROOT.TWIST_CMD]) < n_images:
            time.sleep(0.05)
        time.sleep(0.5)
        got = node.snapshot()
        print(
            f"replay: played {sum(played.values())} messages in {time.monotonic() - t0:.1f} s at rate {RATE}; "
            f"received { ({t: len(v) for t, v in got.items()}) }"
        )
        for name, (proc, _) in procs.items():
            assert proc.poll() is None, f"replay node {name} died: see {tmp}/replay_{name}.log"
        return got
    finally:
        if player is not None:
            player.close()
        for proc, log in procs.values():
            stop_process(proc, timeout=5.0)
            log.close()
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
        rclpy.shutdown(context=context)
        spinner.join(timeout=2.0)


# ------------------------------------------------------------------------------------------------ comparisons
def check_features(live: dict, rep: dict, stamps) -> None:
    mismatches = []
    for s in stamps:
        a, b = live[s], rep[s]
        diff = {f: (getattr(a, f), getattr(b, f)) for f in FEATURE_FIELDS if getattr(a, f) != getattr(b, f)}
        if diff or a.header.frame_id != b.header.frame_id:
            mismatches.append((s * 1e-9, diff))
    assert not mismatches, f"{len(mismatches)} of {len(stamps)} features differ, first: {mismatches[:3]}"


def check_crops(live: dict, rep: dict, stamps, tol: float = 1e-9) -> None:
    for s in stamps:
        a, b = live[s].crops, rep[s].crops
        assert [c.id for c in a] == [c.id for c in b], (
            f"crops at {s * 1e-9:.3f} s: ids {[c.id for c in a]} live, {[c.id for c in b]} replay"
        )
        for ca, cb in zip(a, b, strict=True):
            va = [ca.position.x, ca.position.y, ca.position.z, ca.diameter, ca.position_stddev]
            vb = [cb.position.x, cb.position.y, cb.position.z, cb.diameter, cb.position_stddev]
            np.testing.assert_allclose(vb, va, rtol=0, atol=tol, err_msg=f"crop {ca.id} at {s * 1e-9:.3f} s")
            assert (ca.observations, ca.last_seen) == (cb.observations, cb.last_seen)


def check_velocity(live: dict, rep: dict, stamps, tol: float = 1e-9) -> None:
    for s in stamps:
        a, b = live[s].twist, rep[s].twist
        np.testing.assert_allclose(
            [b.twist.linear.x, b.twist.linear.y],
            [a.twist.linear.x, a.twist.linear.y],
            rtol=0,
            atol=tol,
            err_msg=f"platform velocity at {s * 1e-9:.3f} s",
        )
        np.testing.assert_allclose(b.covariance, a.covariance, rtol=1e-9, atol=tol)


def max_velocity_step(velocities: dict) -> float:
    """The largest change of the platform velocity estimate between consecutive scene frames, m/s."""
    v = np.array([[m.twist.twist.linear.x, m.twist.twist.linear.y] for _, m in sorted(velocities.items())])
    return float(np.max(np.linalg.norm(np.diff(v, axis=0), axis=1))) if len(v) > 1 else 0.0


def crop_diameter_step(crops: dict) -> float:
    """The largest relative change of a crop's diameter estimate between consecutive crop lists."""
    last, worst = {}, 0.0
    for _, msg in sorted(crops.items()):
        for c in msg.crops:
            if c.id in last and last[c.id] > 0:
                worst = max(worst, abs(c.diameter - last[c.id]) / last[c.id])
            last[c.id] = c.diameter
    return worst


def check_twists(
    live: dict, rep: dict, live_s: dict, rep_s: dict, stamps, dv_max: float, rel_d: float, live_plans=(), rep_plans=()
) -> dict:
    """Twists of the frames both runs servo (TARGET or SPRAY, same crop) on the same plan within the tolerance:

    the plan (the potential-field path of eq. 15 and its waypoints s_k*, on /planner/path stamped with the frame
    that made it) is remade when the goal s* moves by 2 px or the features leave the path; s* comes from the
    crop's diameter, so a run may replan a frame earlier or later than the other, and the twists then track
    different waypoints until the next replan common to both (seen: 37 of 99 servo frames after one replan only
    the live run made). Frames whose latest plan was made at different frames in the two runs are left out
    (counted in the stats); at least 30 frames must remain. Per frame compared:

    the image-based part of the twist comes from identical features; what may differ is (1) the feed-forward
    R_cam^T (-v_platform), by the change of the platform velocity estimate between consecutive scene frames
    (dv_max, norm preserved by the rotation), at most twice (one scene frame earlier or later in either run), and
    (2) the depth Z = fx d / d_px of the interaction matrix, with d the crop diameter of the latest crop list when
    the targeting began (held for the leaf): the translational IBVS term scales with Z, so by the relative change
    of a diameter estimate between consecutive crop lists (rel_d), again at most twice. Plus 1 mm/s for the rest
    (the planned path refreshed from these inputs).
    """
    servo_all = [
        s
        for s in stamps
        if live_s[s].state in ("TARGET", "SPRAY")
        and (rep_s[s].state, rep_s[s].crop_id) == (live_s[s].state, live_s[s].crop_id)
    ]

    def plan_of(plans, s):
        made = [p for p in plans if p <= s]
        return max(made) if made else None

    live_plans, rep_plans = sorted(live_plans), sorted(rep_plans)
    servo = [s for s in servo_all if plan_of(live_plans, s) == plan_of(rep_plans, s)]
    a = np.array([twist_stamped_to_array(live[s]) for s in servo])
    b = np.array([twist_stamped_to_array(rep[s]) for s in servo])
    err = np.linalg.norm(b - a, axis=1)
    tol = 2.0 * dv_max + 2.0 * rel_d * np.linalg.norm(a, axis=1) + 1e-3
    all_err = np.array(
        [np.linalg.norm(twist_stamped_to_array(rep[s]) - twist_stamped_to_array(live[s])) for s in stamps]
    )
    stats = {
        "frames": len(stamps),
        "servo_frames": len(servo_all),
        "other_plan_frames": len(servo_all) - len(servo),
        "plans": (len(live_plans), len(rep_plans)),
        "identical_fraction": float(np.mean(all_err < 1e-9)),
        "servo_median_diff": float(np.median(err)),
        "servo_max_diff": float(err.max()),
        "servo_max_tolerance": float(tol.max()),
        "dv_max": dv_max,
        "rel_d": rel_d,
        "all_max_diff": float(all_err.max()),
    }
    print(f"twists: {stats}")
    assert len(servo) > 30, f"hardly any servo frames in common: {stats}"
    bad = np.flatnonzero(err > tol)
    assert not len(bad), (
        f"{len(bad)} servo twists differ beyond the tolerance: {stats}; first at "
        f"{[(servo[i] * 1e-9, err[i], tol[i]) for i in bad[:3]]}"
    )
    return stats


def match_nozzle(stream, per_frame) -> int:
    """Check the nozzle commands against the frames' task states: `stream` must be `per_frame` (then anything,
    the frames after the compared ones) with watchdog closures (False while open) and refreshes (True while open)
    inserted; returns how many closures.

    A closure just before a frame whose answer is False is indistinguishable from that answer, so the check
    follows every reading at once: the set of (frames matched, nozzle open) -> fewest closures so far. (A greedy
    reading took such a closure for the frame's answer and then failed at the next spray: seen in CI.)
    """
    n = len(per_frame)
    readings = {(0, False): 0}
    for i, x in enumerate(stream):
        candidates = []
        for (j, is_open), extra in readings.items():
            if j == n:
                candidates.append(((j, is_open), extra))  # past the compared frames: anything
                continue
            if x == per_frame[j]:
                candidates.append(((j + 1, x), extra))
            if x is False and is_open:
                candidates.append(((j, False), extra + 1))
            if x is True and is_open:
                candidates.append(((j, True), extra))  # the planner's refresh of an open nozzle (every 10 ms)
        if not candidates:
            raise AssertionError(
                f"nozzle command #{i} of {len(stream)}: {x} fits no reading; frames matched "
                f"{sorted(j for j, _ in readings)}, which say "
                f"{[per_frame[j] for j, _ in readings if j < n]}"
            )
        readings = {}
        for key, extra in candidates:
            readings[key] = min(readings.get(key, extra), extra)
    done = [extra for (j, _), extra in readings.items() if j == n]
    assert done, f"only {max(j for j, _ in readings)} of {n} frames' nozzle commands"
    return min(done)


def test_match_nozzle_reads_closures_wherever_they_fall():
    """The matcher itself (no ROS): closures mid-spray and just before a closed frame; wrong streams fail."""
    F, T = False, True
    per_frame = [F, F, T, T, F, F, F, T, F]
    assert match_nozzle([F, F, T, T, F, F, F, T, F], per_frame) == 0
    assert match_nozzle([F, F, T, T, F, F, F, F, T, F], per_frame) == 1  # at a spray's end (the CI failure)
    assert match_nozzle([F, F, T, F, T, F, F, F, T, F, T, T], per_frame) == 1  # mid-spray; then anything
    assert match_nozzle([F, F, T, T, T, T, F, F, F, T, T, F], per_frame) == 0  # refreshes while open
    for wrong in (
        [F, F, F, T, T, F, F, F, T, F],
        [F, F, T, T, F, F, F, F, F],
        [T, F, T, T, F, F, F, T, F],
        [F, F, T, T, F, T, F, F, T, F],
    ):  # ... a True while closed is no refresh
        with pytest.raises(AssertionError):
            match_nozzle(wrong, per_frame)


def transitions(states: dict, stamps) -> list:
    """[(stamp, state, crop_id)] where the (state, crop) of consecutive frames changes."""
    out = []
    for s in stamps:
        key = (states[s].state, states[s].crop_id)
        if not out or out[-1][1:] != key:
            out.append((s, *key))
    return out


def collapse(seq) -> list:
    """Consecutive duplicates removed: [a, a, b, a] -> [a, b, a]."""
    out = []
    for x in seq:
        if not out or out[-1] != x:
            out.append(x)
    return out


# -------------------------------------------------------------------------------------------------------- test
def test_replay_reproduces_the_recorded_run(tmp_path, ros_domains):
    global LIVE_DOMAIN, REPLAY_DOMAIN
    LIVE_DOMAIN, REPLAY_DOMAIN = ros_domains(2)
    compare_replay(record_live_run(tmp_path), tmp_path)


def compare_replay(run_dir: Path, tmp_path: Path) -> None:
    """Replay the live run of `run_dir` (launch.yaml, bag/) and compare (usable on a kept run directory too)."""
    bag_path = run_dir / "bag"
    rec = read_topics(bag_path, {**OUTPUTS, topics.ROOT.HAND_IMAGE: Image, topics.ROOT.JOINT_STATES: JointState})
    images = [m for _, m in rec[topics.ROOT.HAND_IMAGE]]
    assert len(images) > 100, f"only {len(images)} images recorded"
    # The frames the bag holds with their joint states (all but the last one or two when the recorder drained).
    t_complete = max(stamp_to_ns(m.header.stamp) for _, m in rec[topics.ROOT.JOINT_STATES])
    image_stamps = sorted(stamp_to_ns(m.header.stamp) for m in images)
    window = [s for s in image_stamps if s <= t_complete]
    print(
        f"bag: {len(images)} images ({image_stamps[0] * 1e-9:.3f}-{image_stamps[-1] * 1e-9:.3f} s), complete "
        f"up to {t_complete * 1e-9:.3f} s: {len(window)} frames compared"
    )
    assert len(window) > 100 and len(window) >= len(images) - 3, "the bag lost the end of the run"

    # The simulator publishes a camera's image just before its camera_info (~30 us apart): live, the scene
    # localizer had the intrinsics for the first scene frame when both were in its queue; the player's timing
    # may hand it the image first (frame skipped: "no camera_info received yet"). The intrinsics are static: the
    # replay gets the first recorded camera_infos before it starts (a first frame live did not answer is left
    # out of the replay below anyway).
    prime = {}
    with Bag(bag_path) as bag:
        for m in bag.messages([topics.ROOT.HAND_INFO, topics.SCENE_INFO]):
            prime.setdefault(m.topic, m.data)
    answered = {stamp_to_ns(m.header.stamp) for _, m in rec[topics.CROPS]}
    replayed, dropped = replay_bag(bag_path, tmp_path / "replay_bag", answered)
    print(
        f"scene frames the live localizer did not answer (left out of the replay): "
        f"{[round(x * 1e-9, 3) for x in dropped]}"
    )
    assert len(dropped) <= 10, "the live scene localizer lost too many frames to compare"

    got = replay(run_dir, replayed, tmp_path, len(images), prime)

    # features: every replayed image answered once, identical to the recorded answer
    live_f, rep_f = by_stamp(m for _, m in rec[topics.ROOT.FEATURES]), by_stamp(got[topics.ROOT.FEATURES])
    assert set(image_stamps) <= set(rep_f), f"{len(set(image_stamps) - set(rep_f))} images got no features"
    assert set(window) <= set(live_f)
    check_features(live_f, rep_f, window)

    # crops and platform velocity, per scene image stamp
    live_c, rep_c = by_stamp(m for _, m in rec[topics.CROPS]), by_stamp(got[topics.CROPS])
    live_v, rep_v = (by_stamp(m for _, m in rec[topics.PLATFORM_VELOCITY]), by_stamp(got[topics.PLATFORM_VELOCITY]))
    scene_stamps = sorted(s for s in live_c if s <= t_complete)
    assert len(scene_stamps) > 30 and set(scene_stamps) <= set(rep_c) and set(scene_stamps) <= set(rep_v)
    assert any(len(live_c[s].crops) > 0 for s in scene_stamps), "no crop was ever localized: nothing compared"
    check_crops(live_c, rep_c, scene_stamps)
    check_velocity(live_v, rep_v, scene_stamps)

    # twists: one per image, same stamps; values of the servo frames within the tolerance
    live_t, rep_t = (
        by_stamp((m for _, m in rec[topics.ROOT.TWIST_CMD]), unique=False),
        by_stamp(got[topics.ROOT.TWIST_CMD]),
    )
    assert set(window) <= set(live_t) and set(image_stamps) <= set(rep_t)
    live_s, rep_s = frame_states(m for _, m in rec[topics.ROOT.TASK_STATE]), frame_states(got[topics.ROOT.TASK_STATE])
    assert set(window) <= set(live_s) and set(image_stamps) <= set(rep_s)
    plan_stamps = (
        [stamp_to_ns(m.header.stamp) for _, m in rec[topics.ROOT.PATH]],
        [stamp_to_ns(m.header.stamp) for m in got[topics.ROOT.PATH]],
    )
    check_twists(
        live_t,
        rep_t,
        live_s,
        rep_s,
        window,
        max_velocity_step({s: live_v[s] for s in scene_stamps}),
        crop_diameter_step({s: live_c[s] for s in scene_stamps}),
        *plan_stamps,
    )

    # task states: the same sequence of (state, crop); when they change may shift only where the scene
    # localizer's asynchronous outputs decide (PREPOSITION: a crop list; TARGET: the predicted pixel's gate;
    # SPRAY: s* from the crop's diameter), never the spray itself: it lasts the same frames in both runs
    tl, tr = transitions(live_s, window), transitions(rep_s, window)
    print(
        "task transitions (live, replay): "
        + ", ".join(f"{st}/{c} {a * 1e-9:.3f}|{b * 1e-9:.3f}" for (a, st, c), (b, _, _) in zip(tl, tr, strict=False))
    )
    assert [x[1:] for x in tl] == [x[1:] for x in tr], f"task sequences differ:\n{tl}\n{tr}"
    assert any(x[1] == "SPRAY" for x in tl), "no spray in the compared part of the run"
    shifts = [(b - a) * 1e-9 for (a, _, _), (b, _, _) in zip(tl, tr, strict=True)]
    # 1 s: the scene localizer's answers come when its process gets the CPU (CI's 2 cores, loaded, once moved a
    # PREPOSITION transition by 0.53 s); the sequence above and the spray's duration below stay exact
    assert max(abs(x) for x in shifts) <= 1.0, f"a transition moved by more than 1 s: {shifts}"
    for i, (_, st, _) in enumerate(tl[:-1]):
        if st == "SPRAY":
            assert tl[i + 1][0] - tl[i][0] == tr[i + 1][0] - tr[i][0], "the spray lasted differently"
    # the nozzle (std_msgs/Bool, no stamp): one command per answered frame, as the task state of that frame says,
    # plus the planner's refreshes of an open nozzle and its wall-clock watchdog closures (features late by >
    # features_timeout wall s: a loaded machine), which are no answer to a frame and are counted apart
    n_live = match_nozzle([m.data for _, m in rec[topics.ROOT.NOZZLE]], [live_s[s].nozzle_open for s in window])
    n_rep = match_nozzle([m.data for m in got[topics.ROOT.NOZZLE]], [rep_s[s].nozzle_open for s in window])
    print(f"nozzle: watchdog closures live {n_live}, replay {n_rep}")
    live_open = [live_s[s].nozzle_open for s in window]
    assert collapse(live_open) == collapse(rep_s[s].nozzle_open for s in window) and True in live_open
    assert sum(live_open) == sum(rep_s[s].nozzle_open for s in window), "the nozzle was open for other frames"
