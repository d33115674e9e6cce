"""Running a node: init, spin, a clean exit on Ctrl-C or SIGTERM, and a last word before the context goes.

The stop signals only set a flag (`StopFlag`): no exception is raised from a signal handler. A KeyboardInterrupt
raised wherever the signal happens to land (inside rclpy's `take_message`, which turns it into a RuntimeError,
or inside a C++ executor's callback) made nodes exit 1 with a traceback on clean stops (issue 14.10). The spin
loop returns to Python every `SPIN_TIMEOUT_S`, sees the flag and leaves; the nodes' `on_shutdown()` run while
the context still works; the process exits 0. A node that runs its own loop in the main thread (the simulator)
is run by `run_node` instead: the same flag, spun in a thread beside its loop.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

import rclpy
import rclpy.logging
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from ..config import ConfigError, describe
from ..errors import InvalidInputError

SPIN_TIMEOUT_S = 0.05  # how often the spin loop looks at the stop flag (the latency of a stop)
LAST_WORD_TIMEOUT_S = 1.0  # at most this long for the subscribers to acknowledge what on_shutdown published
RUN_LAST_WORD_S = 0.2  # run_node: how long the final messages of a finished run get to leave
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopFlag:
    """SIGINT / SIGTERM recorded, never raised: `stop = StopFlag().install()`, then `while not stop: spin`.

    The handler only stores the signal, counts it and sets an Event (all safe wherever the interpreter runs it,
    also in the middle of a C++ call that runs Python code); `on_stop` callbacks, for what must react at once
    from another thread (e.g. shut a context down to end a loop that watches `rclpy.ok()`), run in a helper
    thread, never in the handler itself."""

    def __init__(self):
        self.signum: int | None = None  # the first stop signal
        self.count = 0  # stop signals received
        self._event = threading.Event()

    def install(self, signals=STOP_SIGNALS) -> StopFlag:
        for sig in signals:
            signal.signal(sig, self._handler)
        return self

    def _handler(self, signum, _frame) -> None:
        if self.signum is None:
            self.signum = signum
        self.count += 1
        self._event.set()

    def set(self, signum: int | None = None) -> None:
        """Request the stop from code (the same as receiving `signum`)."""
        self._handler(signum, None)

    def is_set(self) -> bool:
        return self._event.is_set()

    __bool__ = is_set

    def wait(self, timeout: float | None = None) -> bool:
        return self._event.wait(timeout)

    def on_stop(self, callback) -> threading.Thread:
        """Run `callback()` in a daemon thread as soon as the flag is set (not from the signal handler)."""

        def run():
            self._event.wait()
            callback()

        thread = threading.Thread(target=run, name="stop-flag", daemon=True)
        thread.start()
        return thread

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum else "stop requested"


HELP_FLAGS = ("-h", "--help")


def help_requested(args=None) -> bool:
    """-h / --help among the program's own arguments (those before --ros-args) of `args` (rclpy's: the whole
    argv, sys.argv when None)."""
    argv = list(sys.argv if args is None else args)
    if "--ros-args" in argv:
        argv = argv[: argv.index("--ros-args")]
    return any(a in HELP_FLAGS for a in argv)


def _setting_line(s) -> str:
    kind = s.type.__name__ if s.item_type is None else f"list of {s.item_type.__name__}"
    unit = f" [{s.unit}]" if s.unit else ""
    bound = f" in [{s.range[0]}, {s.range[1]}]" if s.range else (f" one of {list(s.choices)}" if s.choices else "")
    default = list(s.default) if s.type is tuple else s.default
    return f"  {s.name} ({kind}{unit}{bound}, default {default!r}): {s.description}"


def node_help(prog: str, node_factory, config=None) -> str:
    """The usage text of a node's program: how to give it ROS arguments, the first paragraph of its module's
    docstring, and every parameter of its typed configuration (`config`: name, type, unit, range or choices,
    default, description; `spray_core.config.describe`)."""
    module = sys.modules.get(getattr(node_factory, "__module__", ""), None)
    about = ((module.__doc__ if module is not None else None) or "").strip().split("\n\n")[0]
    lines = [
        f"usage: {prog} [-h] [--ros-args [-p NAME:=VALUE] [--params-file FILE] [-r __node:=NAME] ...]",
        "",
        *([about, ""] if about else []),
        "options:",
        "  -h, --help  show this help (the parameters below) and exit; nothing is started",
        "  --ros-args  ROS arguments: parameters, params files, remappings (ros2 run's conventions)",
    ]
    if config is not None:
        lines += ["", f"parameters ({config.__name__}; ROS parameter name (type [unit] range, default): what):"]
        lines += [_setting_line(s) for s in describe(config)]
    return "\n".join(lines)


def _print_help(node_factory, config, prog: str | None = None) -> int:
    try:
        print(node_help(prog or os.path.basename(sys.argv[0]), node_factory, config), flush=True)
    except BrokenPipeError:  # `--help | head`: the reader has what it wanted
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at the exit's flush
    return 0


def _wait_for_acks(nodes, timeout_s: float) -> None:
    """Wait (at most timeout_s in all) until the reliable publishers' messages are acknowledged by their
    subscribers: a node destroyed right after its last publish (the planner's nozzle=false) may otherwise take the
    message with it."""
    if not rclpy.ok():
        return
    from rclpy.duration import Duration

    deadline = time.monotonic() + timeout_s
    for node in nodes:
        for pub in list(node.publishers):
            left = deadline - time.monotonic()
            if left <= 0:
                return
            try:
                pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
            except Exception:  # noqa: BLE001 - a publisher already gone: nothing to wait for
                pass


def spin_node(node_factory, args=None, executor_kind: str = "events", config=None) -> int:
    """Every node's entry (`def main(args=None) -> int: return spin_node(MyNode, args)`): create the node, spin it
    until Ctrl-C / SIGTERM, then call its `on_shutdown()` (if it has one) while the context still works: the
    place to close the nozzle or zero a command before the node goes. Returns the exit code: 0, or 2 for a node
    that refused its configuration (a bad parameter, said in one line on stderr instead of a traceback).

    rclpy's own signal handlers shut the context down first, after which nothing can be published, so they are
    off here; both signals set a StopFlag instead (no KeyboardInterrupt), which the spin loop checks at least
    every SPIN_TIMEOUT_S, so the signal is seen even when no message arrives.

    By the EventsExecutor: rebuilding the wait set for every callback made the SingleThreadedExecutor itself most
    of a busy node's CPU (the evaluator: 0.24 cores in a realtime run, 70 % of it in the executor).

    -h / --help (before --ros-args) prints the usage with every parameter of `config` (the node's typed
    configuration class) and returns 0 before rclpy is initialized: no node, no DDS participant, no file.
    """
    if help_requested(args):
        return _print_help(node_factory, config)
    return spin_nodes([node_factory], args, executor_kind)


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
                "SingleThreadedExecutor"
            )
            return SingleThreadedExecutor()
        return EventsExecutor()
    raise ValueError(f"unknown executor {kind!r}: one of {', '.join(EXECUTORS)}")


def spin_nodes(node_factories, args=None, executor_kind: str = "events") -> int:
    """`spin_node` for several nodes in one process and one executor (a container): created in order, their
    `on_shutdown()` called in the same order at the end (each even when an earlier one failed), then destroyed.
    A factory that raises stops the process (a configuration error: exit code 2; anything else propagates); the
    nodes already created still get their last word."""
    if executor_kind not in EXECUTORS:  # before init: nothing to clean up
        raise ValueError(f"unknown executor {executor_kind!r}: one of {', '.join(EXECUTORS)}")
    stop = StopFlag().install()  # before init: a signal during startup is not lost either
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    nodes = []
    code = 0
    executor = make_executor(executor_kind)
    try:
        for factory in node_factories:
            if stop:
                break
            node = factory()
            nodes.append(node)
            executor.add_node(node)
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
    except ExternalShutdownException:
        pass
    except (ConfigError, InvalidInputError) as exc:  # a bad parameter: the node said why, no traceback
        print(f"{os.path.basename(sys.argv[0])}: invalid configuration: {exc}", file=sys.stderr)
        code = 2
    finally:
        # A second signal while we clean up only counts on the flag (the launcher's SIGKILL bounds the wait).
        for node in nodes:
            hook = getattr(node, "on_shutdown", None)
            if hook is not None and rclpy.ok():
                try:
                    hook()
                except Exception as exc:  # noqa: BLE001 - a failing last word must not hide the exit
                    node.get_logger().error(f"on_shutdown failed: {exc}")
        _wait_for_acks(nodes, LAST_WORD_TIMEOUT_S)  # the last words delivered before the publishers go
        for node in nodes:
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        if rclpy.ok():
            rclpy.shutdown()
    return code


def run_node(node_factory, args=None, *, name: str, executor_kind: str = "single_threaded", config=None) -> int:
    """For a node whose own loop runs in the main thread (the simulator): create it, spin it in a thread, call
    `node.run(stop)` and return the process's exit code: 0, or 2 for an invalid configuration (said on stderr as
    "<name>: invalid configuration: ...").

    SIGINT/SIGTERM only set the StopFlag `stop` (no KeyboardInterrupt raised wherever the signal lands, e.g.
    inside a take_message, issue 14.10); `run` watches it, ends, and publishes its last word (what the run did
    until the stop) before the context goes. An error after a stop signal (a publish racing the shutdown) is not
    one; then the context is shut down, which wakes the executor, and the node destroyed. -h / --help: the
    usage with `config`'s parameters, exit 0, nothing started (as `spin_node`)."""
    if help_requested(args):
        return _print_help(node_factory, config, name)
    stop = StopFlag().install()  # before init: a signal during startup is not lost either
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    executor = make_executor(executor_kind)
    spinner = None
    code = 0
    try:
        node = node_factory()
        executor.add_node(node)
        spinner = threading.Thread(target=_spin, args=(executor,), daemon=True)
        spinner.start()
        node.run(stop)
        time.sleep(RUN_LAST_WORD_S)
    except ExternalShutdownException:
        pass
    except (ConfigError, InvalidInputError) as exc:  # ParameterError is a ConfigError
        print(f"{name}: invalid configuration: {exc}", file=sys.stderr)
        code = 2
    except Exception:
        if rclpy.ok() and not stop:  # a real error
            raise
    finally:
        rclpy.try_shutdown()  # wakes the executor (the stop thread may be shutting it down too)
        executor.shutdown(timeout_sec=2.0)
        if spinner is not None:
            spinner.join(timeout=2.0)
        if node is not None:
            node.destroy_node()
    return code


def _spin(executor) -> None:
    try:
        executor.spin()
    except ExternalShutdownException:
        pass
    except Exception:  # noqa: BLE001 - a callback racing the context shutdown after a stop signal
        if rclpy.ok():
            raise
