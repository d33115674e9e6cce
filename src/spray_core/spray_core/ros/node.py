"""Running a node: init, spin, a clean exit on Ctrl-C or SIGTERM, and a last word before the context goes."""

from __future__ import annotations

import signal

import rclpy
import rclpy.logging
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions


def _interrupt(*_):
    raise KeyboardInterrupt


def spin_node(node_factory, args=None) -> None:
    """Create the node, spin it until Ctrl-C / SIGTERM, then call its `on_shutdown()` (if it has one) while the
    context still works: the place to close the nozzle or zero a command before the node goes.

    rclpy's own signal handlers shut the context down first, after which nothing can be published, so they are
    off here and both signals raise KeyboardInterrupt instead; the spin returns to Python at least every 0.1 s so
    the signal is seen even when no message arrives.
    """
    spin_nodes([node_factory], args)


EXECUTORS = ("single_threaded", "events")


def make_executor(kind: str = "single_threaded"):
    """rclpy's SingleThreadedExecutor, or its EventsExecutor (rclpy.experimental: C++, no wait set rebuilt per
    callback; about 6x less CPU per callback with a container's ~80 entities, measured in docs/RESULTS.md §4)."""
    if kind == "single_threaded":
        return SingleThreadedExecutor()
    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:  # rclpy before Jazzy's 7.1.4 (2025-04) has none: run, but say so
            rclpy.logging.get_logger("spray_core").warning(
                "this rclpy has no EventsExecutor (rclpy.experimental, Jazzy >= 7.1.4): using the "
                "SingleThreadedExecutor")
            return SingleThreadedExecutor()
        return EventsExecutor()
    raise ValueError(f"unknown executor {kind!r}: one of {', '.join(EXECUTORS)}")


def spin_nodes(node_factories, args=None, executor_kind: str = "single_threaded") -> None:
    """`spin_node` for several nodes in one process and one executor (a container): created in order, their
    `on_shutdown()` called in the same order at the end (each even when an earlier one failed), then destroyed.
    A factory that raises stops the process; the nodes already created still get their last word."""
    if executor_kind not in EXECUTORS:  # before init: nothing to clean up
        raise ValueError(f"unknown executor {executor_kind!r}: one of {', '.join(EXECUTORS)}")
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)
    nodes = []
    executor = make_executor(executor_kind)
    try:
        for factory in node_factories:
            node = factory()
            nodes.append(node)
            executor.add_node(node)
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        # No second signal while we clean up.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        for node in nodes:
            hook = getattr(node, "on_shutdown", None)
            if hook is not None and rclpy.ok():
                try:
                    hook()
                except Exception as exc:  # noqa: BLE001 - a failing last word must not hide the exit
                    node.get_logger().error(f"on_shutdown failed: {exc}")
        for node in nodes:
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        if rclpy.ok():
            rclpy.shutdown()
