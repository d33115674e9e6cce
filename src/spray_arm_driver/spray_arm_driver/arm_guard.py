"""The arm guard: a small long-lived node that stops the arm the moment it is told to (the launcher's stop on a
node's death, issue 14.5). Started with the graph, so its publishers are matched long before any death, and it
publishes nothing until triggered.

    arm_guard [--duration 1.0] [--rate 20] [--once] --ros-args -r __node:=arm_guard -p use_sim_time:=true

Trigger: SIGUSR1 (the supervisor sends it as soon as its waitpid sees a required node die; the launcher's exec
wrapper also makes SIGUSR1 the guard's death signal, so a launcher killed by `kill -9` gets the arm stopped too).
The guard then publishes at once, and at `--rate` Hz for `--duration` s:
- sensor_msgs/JointState on /arm/joint_velocity_cmd: names = spray_core.arm_model.ACTIVE_JOINTS, velocity 0,
  header.stamp = the node's clock (sim time from /clock when use_sim_time, else wall time);
- std_msgs/Bool(False) on /spray/nozzle;
- with `--ros2-control-topic T --ros2-control-joints a,b,...` (the driver's `backend: ros2_control`) also
  std_msgs/Float64MultiArray zeros, one per joint of the controller, on T: a forward_command_controller holds its
  last command with no timeout, so after the driver's death only this stops the arm;
waits until the reliable messages are acknowledged (at most 1 s) and prints `arm guard: stop sent: ...` (the
launcher waits for that line). Then it waits for the next trigger; when its launcher is gone it exits.
SIGINT / SIGTERM end it quietly (exit 0), also in the middle of a stop. `--once` stops the arm at once and exits
(the old one-shot helper, for use by hand).

No signal handler runs here: the three signals are blocked in every thread (the mask is set before rclpy starts
its threads, and the launcher's wrapper blocks SIGUSR1 before exec, so a trigger that comes while the guard is
still starting waits, pending) and taken synchronously by the main thread with sigwaitinfo; an executor thread
spins the node for /clock.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time

TRIGGER = signal.SIGUSR1
ENDS = {signal.SIGINT, signal.SIGTERM}
STOP_SENT = "arm guard: stop sent"  # the line the launcher waits for
READY = "arm guard ready"


def say(text: str) -> None:
    """A line on stdout (the launcher's log pipe). Never fails: after the launcher's death the pipe has no reader
    (EPIPE), and the stop must go on all the same."""
    try:
        print(text, flush=True)
    except OSError:
        pass


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="arm_guard", description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=1.0, help="s of zero commands after a trigger")
    ap.add_argument("--rate", type=float, default=20.0, help="Hz of the zero commands during a stop")
    ap.add_argument("--once", action="store_true", help="stop the arm at once (after --wait for subscribers), exit")
    ap.add_argument("--wait", type=float, default=2.0, help="--once: s to wait for subscribers first")
    ap.add_argument(
        "--ros2-control-topic",
        default="",
        help="also zero this JointGroupVelocityController commands topic (std_msgs/Float64MultiArray)",
    )
    ap.add_argument("--ros2-control-joints", default="", help="that controller's joints, comma separated (one 0 each)")
    ap.add_argument(
        "--arm-namespaces",
        default="",
        help="a robot of several arms: the arms' namespaces, comma separated (/arm_front,/arm_rear): each arm "
        "stopped on its own topics (default: the node's namespace, one arm)",
    )
    return ap


def controller_zero(topic: str, joints: str) -> list[float] | None:
    """The zero command of the ros2_control controller given by --ros2-control-topic/-joints (None without one);
    ValueError for a topic without joints, or joints that lack one of ours."""
    from spray_core.arm_model import ACTIVE_JOINTS

    from .controller_joints import controller_joint_index

    names = [n.strip() for n in joints.split(",")] if joints.strip() else []
    if not topic.strip():
        if names:
            raise ValueError("--ros2-control-joints without --ros2-control-topic")
        return None
    controller_joint_index(names, ACTIVE_JOINTS)
    return [0.0] * len(names)


def _arguments(argv):
    """(the parsed arguments, the controller's zero command or None); ValueError for values that cannot work."""
    from rclpy.utilities import remove_ros_args

    args = _parser().parse_args(remove_ros_args(argv)[1:])
    if args.duration < 0 or args.rate <= 0:
        raise ValueError("--duration must be >= 0 and --rate > 0")
    return args, controller_zero(args.ros2_control_topic, args.ros2_control_joints)


def _controller_stops(node, topic: str, zero):
    """([publisher], publish its zero) for the ros2_control controller; ([], no-op) without one. QoS as the
    driver's backend."""
    if zero is None:
        return [], lambda: None
    from std_msgs.msg import Float64MultiArray

    from spray_core.ros import qos

    pub, msg = node.create_publisher(Float64MultiArray, topic, qos.LATEST_QOS), Float64MultiArray(data=zero)
    return [pub], lambda: pub.publish(msg)


def _arm_publishers(node, namespaces: str):
    """The zero-command and nozzle publishers of every arm named: one guard stops the arms of its launcher (on one
    computer all of them; on an arm's computer that arm, the graph's ${arm_namespaces}). `namespaces`: comma
    separated, '' = the node's own (one arm)."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool

    from spray_core.ros import qos, topics

    names = [n.strip() for n in namespaces.split(",") if n.strip()] or [None]

    def topic(ns, name):
        return name if ns is None else topics.arm_topic(ns, name)

    vel = [node.create_publisher(JointState, topic(ns, topics.JOINT_VELOCITY_CMD), qos.COMMAND_QOS) for ns in names]
    noz = [node.create_publisher(Bool, topic(ns, topics.NOZZLE), qos.COMMAND_QOS) for ns in names]
    return vel, noz


def _publish_to_each(pubs, msg) -> None:
    for pub in pubs:
        pub.publish(msg)


def _subscribers(pubs) -> str:
    return ", ".join(f"{pub.get_subscription_count()} on {pub.topic_name}" for pub in pubs)


def main(argv=None) -> int:
    argv = sys.argv if argv is None else argv
    # Before anything starts a thread: every thread inherits the mask, so the main thread's sigwaitinfo gets them.
    signal.pthread_sigmask(signal.SIG_BLOCK, {TRIGGER, *ENDS})
    try:
        args, ctl_zero = _arguments(argv)
    except ValueError as exc:
        print(f"arm_guard: error: {exc}", file=sys.stderr)
        return 2

    import rclpy
    from rclpy.duration import Duration
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool

    from spray_core.arm_model import ACTIVE_JOINTS

    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    node = Node("arm_guard")
    vel_pubs, noz_pubs = _arm_publishers(node, args.arm_namespaces)
    extra, publish_controller_stop = _controller_stops(node, args.ros2_control_topic, ctl_zero)
    pubs = [*vel_pubs, *noz_pubs, *extra]
    executor = SingleThreadedExecutor()
    executor.add_node(node)

    def spin():
        try:
            executor.spin()
        except ExternalShutdownException:
            pass

    spinner = threading.Thread(target=spin, name="arm_guard_spin", daemon=True)
    spinner.start()
    names = list(ACTIVE_JOINTS)

    def publish_stop() -> None:
        msg = JointState(name=names, velocity=[0.0] * len(names))
        msg.header.stamp = node.get_clock().now().to_msg()
        _publish_to_each(vel_pubs, msg)  # every arm's zero velocity ...
        _publish_to_each(noz_pubs, Bool(data=False))  # ... and closed nozzle
        publish_controller_stop()

    def stop_arm(trigger_t: float, why: str) -> bool:
        """Zero commands and nozzle=false now and for --duration s; False when SIGINT/SIGTERM cut it short."""
        publish_stop()
        first_ms = (time.monotonic() - trigger_t) * 1e3
        say(f"arm guard: stopping the arm ({why})")
        sent, ended, t0 = 1, False, time.monotonic()
        while time.monotonic() - t0 < args.duration:
            if signal.sigtimedwait(ENDS, 1.0 / args.rate) is not None:
                ended = True
                break
            publish_stop()
            sent += 1
        for pub in pubs:
            pub.wait_for_all_acked(Duration(seconds=1.0))
        say(
            f"{STOP_SENT}: {sent} zero commands ({len(names)} joints) and nozzle=false in "
            f"{time.monotonic() - t0:.2f} s, the first {first_ms:.2f} ms after the trigger; subscribers: "
            f"{_subscribers(pubs)}"
        )
        return not ended

    code = 0
    launcher = os.getppid()
    try:
        clock = "sim time (/clock)" if node.get_parameter("use_sim_time").value else "wall time"
        if args.once:
            end = time.monotonic() + args.wait
            while time.monotonic() < end and any(pub.get_subscription_count() == 0 for pub in pubs):
                if signal.sigtimedwait(ENDS, 0.02) is not None:
                    return 0
            stop_arm(time.monotonic(), "--once")
            return 0
        say(
            f"{READY}: SIGUSR1 stops the arm ({len(names)} joints on "
            f"{', '.join(p.topic_name for p in vel_pubs)}, {', '.join(p.topic_name for p in noz_pubs)}; stamps in "
            f"{clock}); publishing nothing until then"
        )
        while True:
            info = signal.sigwaitinfo({TRIGGER, *ENDS})
            if info.si_signo != TRIGGER:
                break
            if not stop_arm(time.monotonic(), f"SIGUSR1 from pid {info.si_pid}") or os.getppid() != launcher:
                break  # SIGINT/SIGTERM during the stop, or the launcher is gone (the trigger was its death)
    except Exception as exc:  # noqa: BLE001 - a failing guard says why and exits non-zero
        print(f"arm_guard: error: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        code = 1
    finally:
        rclpy.try_shutdown()
        spinner.join(timeout=2.0)
        node.destroy_node()
    return code


if __name__ == "__main__":
    sys.exit(main())
