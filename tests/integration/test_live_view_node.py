"""The live view as a process beside the simulator (realtime), checked by a WebSocket client of this test's own
speaking the Foxglove protocol (subprotocol foxglove.sdk.v1, foxglove.websocket.v1 for older servers): serverInfo
and advertise, subscribe, the binary messageData frames (opcode 1, subscription id u32, log time u64, payload)
decoded: the hand JPEG to the camera's size, the joint state CDR with rclpy to the arm's joints, /tf and
/tf_static (published here); read-only (only the `time` capability, a client
advertise refused, no ROS publisher but /diagnostics) and bound to loopback only.

Run: scripts/run.sh python -m pytest tests/integration/test_live_view_node.py -q
"""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import rclpy
import websockets
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import CompressedImage, JointState

from spray_core.arm_model import ACTIVE_JOINTS
from spray_core.ros import qos, topics
from spray_core.ros.process import child_env, stop_process
from tf2_msgs.msg import TFMessage

ROOT = Path(__file__).resolve().parents[2]
SIM_YAML = ROOT / "src" / "spray_sim" / "config" / "sim.yaml"
LIVE_YAML = ROOT / "src" / "spray_live_view" / "config" / "live_view.yaml"
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
HAND_JPEG = topics.ROOT.HAND_IMAGE + "/compressed"
HAND_RATE = 5.0  # Hz, the live view's limit in this test (the camera: 30)
TF_CHILD = "live_view_test_frame"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class TfPublisher(Node):
    """/tf at 20 Hz and one latched /tf_static, as robot_state_publisher would."""

    def __init__(self, context):
        super().__init__("live_view_test_tf", context=context)
        from geometry_msgs.msg import TransformStamped

        self.tf = self.create_publisher(TFMessage, "/tf", 100)
        self.tf_static = self.create_publisher(TFMessage, "/tf_static", qos.LATCHED_QOS)
        static = TransformStamped()
        static.header.frame_id, static.child_frame_id = topics.BASE_LINK, TF_CHILD + "_static"
        static.transform.translation.z = 0.25
        static.transform.rotation.w = 1.0
        self.tf_static.publish(TFMessage(transforms=[static]))
        self.moving = TransformStamped()
        self.moving.header.frame_id, self.moving.child_frame_id = topics.ODOM, TF_CHILD
        self.moving.transform.rotation.w = 1.0
        self.create_timer(0.05, self._tick)

    def _tick(self):
        self.moving.header.stamp = self.get_clock().now().to_msg()
        self.moving.transform.translation.x += 0.001
        self.tf.publish(TFMessage(transforms=[self.moving]))


@pytest.fixture(scope="module")
def live(module_ros_domain, tmp_path_factory):
    """The simulator (realtime, 2 leaves) and the live view on a free port; /tf published here if possible."""
    logs = tmp_path_factory.mktemp("live_view")
    port = free_port()
    env = child_env(domain_id=module_ros_domain)
    sim_cmd = [sys.executable, "-m", "spray_sim.sim_node", "--ros-args", "--params-file", str(SIM_YAML)]
    sim_cmd += ["-p", "mode:=realtime", "-p", "num_leaves:=2", "-p", "max_sim_time:=120.0"]
    live_cmd = [sys.executable, "-m", "spray_live_view.live_view_node", "--ros-args", "--params-file", str(LIVE_YAML)]
    live_cmd += ["-p", f"port:={port}", "-p", f"hand_image_rate:={HAND_RATE}"]
    procs, context, executor, spinner = [], None, None, None
    try:
        for name, cmd in (("simulator", sim_cmd), ("live_view", live_cmd)):
            log = open(logs / f"{name}.log", "w")  # noqa: SIM115 - closed with the process below
            procs.append((subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT), log))
        context = Context()
        rclpy.init(context=context, domain_id=module_ros_domain)
        probe = Node("live_view_test_probe", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(probe)
        if TFMessage is not None:
            executor.add_node(TfPublisher(context))
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        yield {"port": port, "probe": probe, "logs": logs, "procs": [p for p, _ in procs]}
    finally:
        codes = {}
        for proc, log in reversed(procs):
            codes[proc.args[2]] = stop_process(proc, timeout=10.0)
            log.close()
        if executor is not None:
            executor.shutdown()
        if context is not None:
            rclpy.shutdown(context=context)
        if spinner is not None:
            spinner.join(timeout=5.0)
    assert all(code == 0 for code in codes.values()), (codes, logs)


async def connect(port: int, host: str = "127.0.0.1", timeout: float = 30.0):
    """A client connection, retried while the server is still starting."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return await websockets.connect(f"ws://{host}:{port}", subprotocols=SUBPROTOCOLS, max_size=None)
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.2)


async def handshake(ws, wanted, timeout: float = 20.0):
    """(serverInfo, {topic: advertised channel}) once every topic of `wanted` is advertised."""
    info, channels = None, {}
    deadline = time.monotonic() + timeout
    while info is None or not set(wanted) <= set(channels):
        frame = await asyncio.wait_for(ws.recv(), max(0.1, deadline - time.monotonic()))
        if isinstance(frame, bytes):  # binary: the time broadcast (opcode 2)
            continue
        msg = json.loads(frame)
        if msg["op"] == "serverInfo":
            info = msg
        elif msg["op"] == "advertise":
            channels.update({c["topic"]: c for c in msg["channels"]})
    return info, channels


def message_data(frame: bytes):
    """(subscription id, log time ns, payload) of a messageData frame (opcode 1)."""
    assert frame[0] == 0x01, f"not messageData: opcode {frame[0]}"
    sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
    return sub_id, log_time, frame[13:]


async def receive(port, topics_wanted, done, timeout: float = 60.0):
    """Subscribe to `topics_wanted`, collect {topic: [(log time, payload)]} until done(collected) or timeout."""
    ws = await connect(port)
    try:
        _, channels = await handshake(ws, topics_wanted)
        subs = {i + 1: t for i, t in enumerate(topics_wanted)}
        await ws.send(
            json.dumps(
                {
                    "op": "subscribe",
                    "subscriptions": [{"id": i, "channelId": channels[t]["id"]} for i, t in subs.items()],
                }
            )
        )
        got = {t: [] for t in topics_wanted}
        deadline = time.monotonic() + timeout
        while not done(got) and time.monotonic() < deadline:
            try:
                frame = await asyncio.wait_for(ws.recv(), max(0.1, deadline - time.monotonic()))
            except TimeoutError:
                break
            if isinstance(frame, bytes) and frame[0] == 0x01:
                sub_id, log_time, payload = message_data(frame)
                got[subs[sub_id]].append((time.monotonic(), log_time, payload))
        return got, channels
    finally:
        await ws.close()


def test_server_is_read_only(live):
    async def run():
        ws = await connect(live["port"])
        try:
            info, channels = await handshake(ws, [HAND_JPEG, topics.ROOT.JOINT_STATES])
            # a client channel toward the nozzle: refused, the server has no clientPublish
            await ws.send(
                json.dumps(
                    {
                        "op": "advertise",
                        "channels": [
                            {"id": 1, "topic": topics.ROOT.NOZZLE, "encoding": "cdr", "schemaName": "std_msgs/msg/Bool"}
                        ],
                    }
                )
            )
            await ws.send(b"\x01" + struct.pack("<I", 1) + b"\x00\x01\x00\x00\x01")  # clientMessageData, true
            while True:
                frame = await asyncio.wait_for(ws.recv(), 10.0)
                if isinstance(frame, str) and json.loads(frame)["op"] == "status":
                    return info, channels, json.loads(frame)
        finally:
            await ws.close()

    info, channels, status = asyncio.run(run())
    assert info["capabilities"] == ["time"], info
    assert "clientPublish" in status["message"] and status["level"] == 2, status
    assert channels[topics.ROOT.JOINT_STATES]["schemaEncoding"] == "ros2msg"
    assert channels[topics.ROOT.JOINT_STATES]["schema"].startswith("# This is a message that holds data")
    for raw in (topics.ROOT.HAND_IMAGE, topics.SCENE_IMAGE, topics.ROOT.JOINT_VELOCITY_CMD):
        assert raw not in channels
    probe = live["probe"]
    deadline = time.monotonic() + 15.0
    while "live_view" not in probe.get_node_names() and time.monotonic() < deadline:
        time.sleep(0.1)
    published = {name for name, _ in probe.get_publisher_names_and_types_by_node("live_view", "/")}
    assert published <= {"/diagnostics", "/rosout", "/parameter_events"}, published
    # its ROS services are rclpy's own (parameters, type description), none reachable from a WebSocket client
    services = {name for name, _ in probe.get_service_names_and_types_by_node("live_view", "/")}
    assert all(
        name.startswith("/live_view/") and ("parameter" in name or "type_description" in name) for name in services
    )


def test_hand_jpeg_and_joint_states_decode(live):
    want = [HAND_JPEG, topics.ROOT.JOINT_STATES]
    got, channels = asyncio.run(
        receive(live["port"], want, lambda g: len(g[HAND_JPEG]) >= 12 and g[topics.ROOT.JOINT_STATES])
    )
    assert channels[HAND_JPEG]["schemaName"] == "sensor_msgs/msg/CompressedImage"
    assert len(got[HAND_JPEG]) >= 12, {t: len(v) for t, v in got.items()}
    for _, _, payload in got[HAND_JPEG][:3]:
        msg = deserialize_message(payload, CompressedImage)
        assert msg.format == "jpeg" and msg.header.frame_id == topics.HAND_CAMERA_OPTICAL
        img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
        assert img is not None and img.shape == (480, 640, 3)
        assert img.std() > 5.0  # a rendered row, not a blank frame
    # rate limit (wall clock): frames after the first 1 s, at most rate * T + 2 over a window T
    arrivals = np.array([t for t, _, _ in got[HAND_JPEG]])
    window = arrivals[-1] - arrivals[1]
    print(f"hand JPEG frames: {len(arrivals) - 1} in {window:.2f} s, limit {HAND_RATE} Hz")
    assert len(arrivals) - 1 <= HAND_RATE * window + 2 + 1  # + 1: arrival jitter of the link itself
    js = deserialize_message(got[topics.ROOT.JOINT_STATES][0][2], JointState)
    assert list(js.name) == list(ACTIVE_JOINTS) and len(js.position) == len(ACTIVE_JOINTS)


def own_transforms(got) -> list:
    """The test publisher's moving transforms among the forwarded /tf messages, in arrival order (the simulator
    publishes its odom -> base_link on /tf too)."""
    return [
        t
        for _, _, p in got["/tf"]
        for t in deserialize_message(p, TFMessage).transforms
        if t.child_frame_id == TF_CHILD
    ]


def test_tf_and_tf_static_are_forwarded(live):
    want = ["/tf", "/tf_static"]
    got, channels = asyncio.run(receive(live["port"], want, lambda g: len(own_transforms(g)) >= 3 and g["/tf_static"]))
    assert channels["/tf"]["schemaName"] == "tf2_msgs/msg/TFMessage"
    static = deserialize_message(got["/tf_static"][0][2], TFMessage)
    assert [t.child_frame_id for t in static.transforms] == [TF_CHILD + "_static"]
    xs = [t.transform.translation.x for t in own_transforms(got)]
    assert len(xs) >= 3 and all(b > a for a, b in zip(xs, xs[1:], strict=False))
    # a second viewer gets the latched /tf_static again (the DDS history went to the first)
    again, _ = asyncio.run(receive(live["port"], ["/tf_static"], lambda g: g["/tf_static"], timeout=10.0))
    assert again["/tf_static"], "no /tf_static for a second viewer"


def non_loopback_address() -> str | None:
    """An IPv4 address of this machine that is not loopback (the one a default route would use), or None."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("10.255.255.255", 1))  # no packet is sent for a UDP connect
            addr = s.getsockname()[0]
        except OSError:
            return None
    return None if addr.startswith("127.") else addr


def listening_addresses(port: int) -> list[str]:
    """Local addresses of the TCP sockets listening on `port` (/proc/net/tcp and tcp6, state 0A)."""
    out = []
    for path in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(path).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            addr, port_hex = fields[1].rsplit(":", 1)
            if int(port_hex, 16) == port and fields[3] == "0A":
                out.append(addr)
    return out


def test_listens_on_loopback_only(live):
    port = live["port"]
    asyncio.run(
        receive(port, [topics.ROOT.JOINT_STATES], lambda g: g[topics.ROOT.JOINT_STATES], timeout=20.0)
    )  # it is up
    assert listening_addresses(port) == ["0100007F"], listening_addresses(port)  # 127.0.0.1, nothing else
    addr = non_loopback_address()
    if addr is None:
        pytest.skip("this machine has no non-loopback IPv4 address to try")
    with pytest.raises(OSError):
        socket.create_connection((addr, port), timeout=2.0).close()


class TwoArmInputs(Node):
    """What the rear arm's chain would publish, at 10 Hz: its hand image (a rendered-like frame of a green disc),
    its features and its plan's goal; the front arm publishes nothing."""

    def __init__(self, context, rear: topics.ArmTopics):
        super().__init__("live_view_test_rear_arm", context=context)
        from geometry_msgs.msg import Point32, PolygonStamped
        from sensor_msgs.msg import Image

        from spray_interfaces.msg import MomentFeatures

        self.image = self.create_publisher(Image, rear.HAND_IMAGE, qos.SENSOR_QOS)
        self.features = self.create_publisher(MomentFeatures, rear.FEATURES, qos.COMMAND_QOS)
        self.plan = self.create_publisher(PolygonStamped, rear.IMAGE_WAYPOINTS, qos.PATH_QOS)
        self.MomentFeatures, self.PolygonStamped, self.Point32 = MomentFeatures, PolygonStamped, Point32
        frame = np.full((480, 640, 3), (120, 90, 60), np.uint8)
        cv2.circle(frame, (300, 200), 40, (40, 160, 40), -1)
        from spray_core.ros.conversions import array_to_image

        self.frame = array_to_image(frame, "rgb8", frame_id="arm_rear/" + topics.HAND_CAMERA_OPTICAL)
        self.create_timer(0.1, self._tick)

    def _tick(self):
        stamp = self.get_clock().now().to_msg()
        self.frame.header.stamp = stamp
        self.image.publish(self.frame)
        plan = self.PolygonStamped()
        plan.header.stamp = stamp
        plan.polygon.points = [self.Point32(x=320.0, y=240.0, z=90.0)]  # s* = (320, 240, 90) px
        self.plan.publish(plan)
        f = self.MomentFeatures(status=self.MomentFeatures.STATUS_OK, xg=300.0, yg=200.0, size=80.0)
        f.header.stamp = stamp
        self.features.publish(f)


def test_several_arms_each_in_its_namespace(ros_domain):
    """The graph's two-arm robot: each arm's hand JPEG and computed channels in its namespace, fed by that arm's
    topics only (the rear arm's inputs reach the rear channels, nothing reaches the front arm's)."""
    port = free_port()
    cmd = [sys.executable, "-m", "spray_live_view.live_view_node", "--ros-args", "--params-file", str(LIVE_YAML)]
    cmd += ["-p", f"port:={port}", "-p", "robot_geometry:=robot_two_arms.yaml"]
    rear, front = topics.ArmTopics("/arm_rear"), topics.ArmTopics("/arm_front")
    rear_jpeg, rear_error = rear.HAND_IMAGE + "/compressed", "/arm_rear/live_view/feature_error"
    front_error = "/arm_front/live_view/feature_error"
    proc = subprocess.Popen(cmd, env=child_env(domain_id=ros_domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    context, executor, spinner = Context(), None, None
    try:
        rclpy.init(context=context, domain_id=ros_domain)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(TwoArmInputs(context, rear))
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        want = [rear_jpeg, rear_error, front_error, front.HAND_IMAGE + "/compressed"]
        got, channels = asyncio.run(
            receive(port, want, lambda g: len(g[rear_jpeg]) >= 3 and len(g[rear_error]) >= 3, timeout=40.0)
        )
    finally:
        code = stop_process(proc, timeout=10.0)
        out = proc.stdout.read().decode(errors="replace")
        if executor is not None:
            executor.shutdown()
        rclpy.shutdown(context=context)
        if spinner is not None:
            spinner.join(timeout=5.0)
    assert code == 0, out
    assert "of the arms arm_front, arm_rear" in out, out
    for topic in (topics.ROOT.HAND_IMAGE + "/compressed", topics.ROOT.JOINT_STATES, "/live_view/feature_error"):
        assert topic not in channels  # no root-namespace arm on this robot
    assert {"/arm_front/joint_states", "/arm_rear/planner/task_state", topics.SCHEDULER_DECISIONS} <= set(channels)
    assert len(got[rear_jpeg]) >= 3 and len(got[rear_error]) >= 3, {t: len(v) for t, v in got.items()}
    msg = deserialize_message(got[rear_jpeg][0][2], CompressedImage)
    img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (480, 640, 3) and msg.header.frame_id == "arm_rear/" + topics.HAND_CAMERA_OPTICAL
    assert np.allclose(img[200, 300][::-1], (40, 160, 40), atol=12)  # the disc, RGB (decoded BGR)
    from geometry_msgs.msg import Vector3Stamped

    err = deserialize_message(got[rear_error][-1][2], Vector3Stamped).vector
    assert (err.x, err.y, err.z) == (-20.0, -40.0, -10.0)  # s - s* of the rear arm's own inputs
    assert got[front_error] == [] and got[front.HAND_IMAGE + "/compressed"] == []
