"""Console scripts: `bag record|play|info|recover ...`, and `record`, `play`, `info`, `recover` alone.

Bag problems (missing, truncated, corrupt, missing schema, a selection with nothing to play) print `error: <what>`
on stderr and exit with status 2, without starting ROS for info/recover and before any publishing for play. A
topic `play` cannot publish (type not installed, or its recorded type hash is not the installed type's) is
skipped with a warning, as rosbag2 does, unless it was named with --topics (then it is an error). Output into a
pipe that closes early (`info BAG | head`) ends the command quietly (status 141, as a writer killed by SIGPIPE).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import signal
import sys
import threading
import time

from spray_bag.errors import BagError

EXIT_BAG_ERROR = 2


def _record_args(p: argparse.ArgumentParser):
    p.add_argument("topics_pos", nargs="*", metavar="TOPIC", help="topics to record")
    p.add_argument("--topics", nargs="+", default=[], help="topics to record")
    p.add_argument("-a", "--all", action="store_true", help="record every topic (polling the graph)")
    p.add_argument("-e", "--exclude", default="", help="regex of topics not to record")
    p.add_argument("-o", "--output", default=None, help="bag directory (default rosbag2_YYYY_MM_DD-HH_MM_SS)")
    p.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd", help="chunk compression")
    p.add_argument("-b", "--max-bag-size", type=int, default=0, help="split at this many bytes (0: never)")
    p.add_argument("-d", "--max-bag-duration", type=float, default=0.0, help="split after this many s (0: never)")
    p.add_argument("--chunk-size", type=int, default=768 * 1024, help="MCAP chunk size, bytes")
    p.add_argument("--poll-period", type=float, default=0.1, help="graph polling period, s")
    p.add_argument("--include-hidden-topics", action="store_true")
    p.add_argument("--queue-depth", type=int, default=1000, help="subscription history depth")
    p.add_argument(
        "--max-queue-seconds",
        type=float,
        default=1.0,
        help="the writer's queue holds at most this many s (its oldest message); newer ones are dropped "
        "and counted (what a crash can lose)",
    )
    p.add_argument("--max-queue-bytes", type=int, default=256 * 1024 * 1024, help="... and at most this many bytes")
    p.add_argument(
        "--progress-topic",
        default="",
        help="publish sensor_msgs/TimeReference here after each --progress-source message written (the "
        "lockstep simulator waits for it: a lockstep recording loses nothing)",
    )
    p.add_argument("--progress-source", default="/hand_camera/image_raw", help="the topic whose stamps it reports")
    p.add_argument(
        "--flush-interval",
        type=float,
        default=0.5,
        help="s between forced chunk closes (what a crash can lose on top of the queue)",
    )
    p.add_argument(
        "--reorder-window",
        type=float,
        default=2.0,
        help="s of log time a message is held for earlier ones (written in log-time order; later ones are "
        "written out of order, counted)",
    )
    p.add_argument(
        "--image-format",
        choices=("raw", "jpeg", "png"),
        default="raw",
        help="record sensor_msgs/Image topics as image_transport's <topic>/compressed (CompressedImage)",
    )
    p.add_argument("--jpeg-quality", type=int, default=90, help="1-100 (with --image-format jpeg)")
    p.add_argument("--png-level", type=int, default=3, help="0-9 (with --image-format png)")
    p.add_argument(
        "--drain-timeout",
        type=float,
        default=4.0,
        help="s to keep taking queued messages after SIGINT/SIGTERM (until 0.3 s without one)",
    )


DEFAULT_CLOCK_HZ = 100.0
# Low among real-time priorities (the kernel's own threads run at 50, 99): above every normal process only.
DEFAULT_REALTIME_PRIORITY = 10


def _play_args(p: argparse.ArgumentParser):
    p.add_argument("bag", nargs="?", help="bag directory or .mcap file")
    p.add_argument("-r", "--rate", type=float, default=1.0)
    p.add_argument("--start-offset", type=float, default=0.0, help="s after the bag start")
    p.add_argument("-l", "--loop", action="store_true")
    p.add_argument("--topics", nargs="+", default=None)
    p.add_argument("-m", "--remap", nargs="+", default=[], metavar="OLD:=NEW")
    # Optional value as in rosbag2: `--clock BAG` means the default rate (fixed up in _fix_clock_argument).
    p.add_argument(
        "--clock",
        nargs="?",
        const=str(DEFAULT_CLOCK_HZ),
        default=None,
        metavar="HZ",
        help=f"publish /clock at HZ (default {DEFAULT_CLOCK_HZ:g} when given without a value)",
    )
    p.add_argument("--delay", type=float, default=0.0, help="s to wait before playing")
    p.add_argument(
        "--decompress-images",
        action="store_true",
        help="publish each <image>/compressed (png, jpeg) as the raw sensor_msgs/Image on <image>",
    )
    p.add_argument(
        "--wait-for-subscribers",
        type=float,
        default=0.0,
        metavar="S",
        help="wait up to S seconds until every publisher is matched",
    )
    p.add_argument(
        "--read-ahead-mb",
        type=float,
        default=128.0,
        help="MiB of messages read and decompressed ahead of the schedule (the player's memory bound)",
    )
    p.add_argument(
        "--realtime-priority",
        type=int,
        default=DEFAULT_REALTIME_PRIORITY,
        metavar="P",
        help="the publishing thread runs SCHED_FIFO at priority P where permitted (a warning where not; 0: "
        f"normal priority; default {DEFAULT_REALTIME_PRIORITY}): it only sleeps to each deadline and publishes, "
        "and on a loaded machine the scheduler's delays are otherwise most of the lateness",
    )


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _fix_clock_argument(parser: argparse.ArgumentParser, args) -> None:
    """`play --clock BAG`: argparse gives BAG to --clock (its optional value) and leaves no bag; a value that
    is no number, or the only path given, is the bag and the clock runs at its default rate."""
    clock = args.clock
    if clock is not None and args.bag is None and (not _is_number(clock) or os.path.exists(clock)):
        args.bag, clock = clock, str(DEFAULT_CLOCK_HZ)
    if args.bag is None:
        parser.error("the following arguments are required: bag")
    if clock is not None and not _is_number(clock):
        parser.error(f"argument --clock: invalid rate {clock!r} (a number of Hz)")
    args.clock = float(clock) if clock is not None else 0.0
    if args.clock < 0:
        parser.error(f"argument --clock: the rate must be >= 0, got {args.clock:g}")


def run_record(args) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from spray_bag.recorder_node import RecorderNode, RecorderOptions

    output = args.output or datetime.datetime.now().strftime("rosbag2_%Y_%m_%d-%H_%M_%S")
    opts = RecorderOptions(
        output=output,
        topics=list(args.topics_pos) + list(args.topics),
        all_topics=args.all,
        exclude=args.exclude,
        compression=args.compression,
        max_bag_size=args.max_bag_size,
        max_bag_duration_s=args.max_bag_duration,
        chunk_size=args.chunk_size,
        poll_period_s=args.poll_period,
        include_hidden=args.include_hidden_topics,
        queue_depth=args.queue_depth,
        max_queue_s=args.max_queue_seconds,
        max_queue_bytes=args.max_queue_bytes,
        flush_interval_s=args.flush_interval,
        progress_topic=args.progress_topic,
        progress_source=args.progress_source,
        reorder_window_s=args.reorder_window,
        image_format=args.image_format,
        jpeg_quality=args.jpeg_quality,
        png_level=args.png_level,
    )
    stop = threading.Event()
    node = None

    def on_signal(*_):
        # Only flags, never an exception (spray_core.ros.node.StopFlag's rule). First: stop, drain and close;
        # again (a second stop request: the launcher's SIGTERM after its SIGINT): close now, a valid bag without
        # the backlog, rather than the SIGKILL's cut file.
        if stop.is_set() and node is not None:
            node.abandon()
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):  # before init: a signal during startup is not lost
        signal.signal(sig, on_signal)
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = RecorderNode(opts)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop.is_set():
            node.spin_once(executor, 0.05)
        # Drain: the publishers usually stop together with us, and under load the recorder runs seconds behind
        # them; what still waits in the subscriptions' queues belongs in the bag. Take it until the topics have
        # been quiet for a moment (bounded, so a publisher that goes on cannot keep us forever).
        deadline, quiet_since, last = time.monotonic() + args.drain_timeout, time.monotonic(), None
        while time.monotonic() < deadline and not node.abandoned:
            node.spin_once(executor, 0.05)
            count = sum(node.received.values())
            if count != last:
                last, quiet_since = count, time.monotonic()
            elif time.monotonic() - quiet_since > 0.3:
                break
        node.stop()
        print(
            json.dumps(
                {
                    "output": output,
                    "received": dict(node.received),
                    "written": dict(node.written),
                    "dropped": node.dropped,
                    "dropped_queue_full": dict(node.overflow),
                }
            ),
            flush=True,
        )
    finally:
        if node is not None:
            node.stop()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def run_play(args) -> int:
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from spray_bag.player import BagPlayer, PlayOptions, parse_remaps, plan_topics
    from spray_bag.reader import Bag

    opts = PlayOptions(
        rate=args.rate,
        start_offset_s=args.start_offset,
        loop=args.loop,
        topics=args.topics,
        remap=parse_remaps(args.remap),
        clock_hz=args.clock,
        delay_s=args.delay,
        read_ahead_bytes=int(args.read_ahead_mb * 1024 * 1024),
        realtime_priority=args.realtime_priority,
        decompress_images=args.decompress_images,
    )
    if opts.rate <= 0:
        raise BagError(f"rate must be > 0, got {opts.rate:g}")
    with Bag(args.bag) as bag:  # bag errors, and a selection with nothing to play, before ROS starts
        plan_topics(bag, opts)
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("spray_bag_player")
    player = None
    try:
        player = BagPlayer(node, args.bag, opts)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: player.stop())
        if args.wait_for_subscribers > 0:
            player.wait_for_subscribers(args.wait_for_subscribers)
        player.start()
        while not player.join(0.1):
            pass
        if player.error is not None:
            raise player.error
        report = {"published": dict(player.published), "lateness": player.lateness.summary()}
        if player.warnings:
            report["ignored"] = player.warnings
        print(json.dumps(report), flush=True)
    finally:
        if player is not None:
            player.close()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def run_info(args) -> int:
    from spray_bag.reader import info_dict, info_text

    print(json.dumps(info_dict(args.bag)) if args.json else info_text(args.bag))
    return 0


def run_recover(args) -> int:
    from spray_bag.reader import recover

    report = recover(args.bag, output=args.output)
    print(report.text())
    if args.output:
        print(f"recovered bag written to {args.output}")
    return 0 if all(f.complete for f in report.files) or args.output else 1


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="bag", description="rosbag2-compatible MCAP bags")
    sub = parser.add_subparsers(dest="command", required=True)
    _record_args(sub.add_parser("record", help="record topics to a bag"))
    _play_args(sub.add_parser("play", help="play a bag"))
    p = sub.add_parser("info", help="summary of a bag")
    p.add_argument("bag")
    p.add_argument("--json", action="store_true")
    p = sub.add_parser("recover", help="read what a bag that was not closed still holds")
    p.add_argument("bag")
    p.add_argument("-o", "--output", default=None, help="write the readable messages to a new, closed bag")
    return parser


_RUNNERS = {"record": run_record, "play": run_play, "info": run_info, "recover": run_recover}


EXIT_BROKEN_PIPE = 128 + signal.SIGPIPE  # what a shell reports for a writer killed by SIGPIPE (`cat | head`)


def main(argv=None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command == "play":
        _fix_clock_argument(parser, args)
    try:
        code = _RUNNERS[args.command](args)
        sys.stdout.flush()  # here, where a closed pipe is caught, rather than at the interpreter's exit
        return code
    except BagError as exc:
        print(f"error: {exc}", file=sys.stderr, flush=True)
        return EXIT_BAG_ERROR
    except BrokenPipeError:
        # The reader of our output left (`info BAG | head`): no traceback. Python flushes stdout once more at
        # exit, which would fail again: point it at /dev/null first.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return EXIT_BROKEN_PIPE


def _single(command: str):
    def entry(argv=None) -> int:
        argv = sys.argv[1:] if argv is None else argv
        return main([command, *argv])

    return entry


record_main = _single("record")
play_main = _single("play")
info_main = _single("info")
recover_main = _single("recover")

if __name__ == "__main__":
    sys.exit(main())
