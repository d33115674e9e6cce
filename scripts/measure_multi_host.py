#!/usr/bin/env python3
"""Image -> joint command latency of the realtime graph across hosts against one host, in one run.

    scripts/run.sh python scripts/measure_multi_host.py [--seconds 15] [--rounds 2] [--domain 93]
        [--variants one_host,two_hosts,two_hosts_shm[,two_hosts_shm_4mib]] [--method potential_field]
        [--set KEY=VALUE ...]

Hosts are Linux network namespaces on a private subnet (spray_eval.multi_host: a bridge in a switch namespace,
veth pairs; run as root). The variants, alternated `--rounds` times (A B C A B C: each round a fresh graph, so
that the machine's drifting load weighs on all alike), the same processes in each:
- one_host: the shipped graph under one launcher in one namespace, as on one computer (scripts/env.sh: the
  shipped SHM+UDP profile, ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST);
- two_hosts: the robot host (simulator, state publisher, evaluator) and the control host (arm guard, control
  chain, scene localizer), DDS over the veth with the UDP-only profile (SUBNET, the other host as static peer):
  every message between processes goes through a UDP socket, the frames through the network;
- two_hosts_shm: the same split with the shipped profile (SHM between the processes of one host, UDP between
  the hosts: Fast DDS' shared-memory locators carry a host id made of the host's IPv4 addresses, so SHM is not
  used between namespaces): what a real two-computer robot would run with today's profile;
- two_hosts_shm_4mib (not by default): the same with 4 MiB socket buffers on the shipped profile's UDPv4
  transport (a copy of the profile in the work directory), as docs/MULTI_HOST.md recommends.
Realtime mode (the stamps are the wall clock at the image's instant; the namespaces share the machine's clock,
so times on two hosts compare exactly). Two probes (`python -m spray_eval.multi_host probe`), raw subscriptions
keyed by the hand image's stamp, first DDS reception per stamp: on the host running the moment extractor the
features, the twist and the joint command; on the host running the simulator the joint command, where the arm
receives it. Printed per variant: median, p99, max of image stamp -> command at the arm (the figure), of its
stages (stamp -> features: the frame's transport to the extractor and the extraction; features -> twist; twist ->
command; the command's way back to the robot host: each probe's reception includes its own process' scheduling,
so the stages are indicative, and one below zero means the other host's probe was served first), the frames
without an answer, the bytes the robot's eth0 sent per second, the UDP datagrams the kernel dropped for a full
socket receive buffer (/proc/net/snmp RcvbufErrors of both namespaces); then the ratios of the medians and p99s
to one_host. The scenario: 12 leaves, the first at 0.5 m (the planner busy most of the window, as
scripts/measure_latency.py).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import yaml

from spray_eval.latency import percentile_summary
from spray_eval.multi_host import (
    SHIPPED_PROFILE_NAME,
    Host,
    HostNetwork,
    MultiHostGraph,
    NamespacesNotAllowed,
    Probe,
    check_namespaces_allowed,
    default_hosts,
    host_env,
    profile_path,
)

VARIANTS = ("one_host", "two_hosts", "two_hosts_shm", "two_hosts_shm_4mib")
DEFAULT_VARIANTS = VARIANTS[:3]
BUFFERS = "<sendBufferSize>4194304</sendBufferSize><receiveBufferSize>4194304</receiveBufferSize>"
INTERVALS = (  # (name, from (host role, stage) or None for the stamp, to (host role, stage))
    ("stamp->command at the arm", None, ("robot", "command")),
    ("stamp->features", None, ("control", "features")),
    ("features->twist", ("control", "features"), ("control", "twist")),
    ("twist->command", ("control", "twist"), ("control", "command")),
    ("command to the arm's host", ("control", "command"), ("robot", "command")),
)


def shipped_with_buffers(work: Path) -> Path:
    """The shipped profile with 4 MiB socket buffers on its UDPv4 transport (as the UDP-only profile has): what
    docs/MULTI_HOST.md recommends for a multi-computer robot, written into `work`."""
    text = profile_path(SHIPPED_PROFILE_NAME).read_text()
    marker = "<type>UDPv4</type>"
    if text.count(marker) != 1:
        raise RuntimeError(f"the shipped profile has {text.count(marker)} UDPv4 transports, expected one")
    path = work / "fastdds_profile_4mib.xml"
    path.write_text(text.replace(marker, marker + BUFFERS))
    return path


def variant_setup(variant: str, hosts2: list[Host], domain: int, work: Path):
    """(hosts, {host name: env}, robot host name, control host name) of a variant."""
    robot, control = hosts2
    shipped = profile_path(SHIPPED_PROFILE_NAME)
    if variant == "one_host":
        one = Host(robot.name, robot.address, ())
        return [one], {one.name: host_env(one, [one], domain, shipped, "LOCALHOST", False)}, one.name, one.name
    profile = {"two_hosts_shm": shipped, "two_hosts_shm_4mib": shipped_with_buffers(work)}.get(variant)
    envs = {h.name: host_env(h, hosts2, domain, profile, "SUBNET") for h in hosts2}
    return hosts2, envs, robot.name, control.name


def one_round(variant: str, net: HostNetwork, hosts2: list[Host], args, work: Path) -> dict:
    work.mkdir(parents=True, exist_ok=True)
    hosts, envs, robot, control = variant_setup(variant, hosts2, args.domain, work)
    scenario = work / "scenario.yaml"
    scenario.write_text(yaml.safe_dump({"row": {"first_leaf_x": args.first_leaf_x}}))
    common = [
        "mode=realtime",
        "record=false",
        f"method={args.method}",
        f"simulator.parameters.num_leaves={args.leaves}",
        f"simulator.parameters.scenario_file={scenario}",
        *args.set,
    ]
    graph = MultiHostGraph(hosts, net, args.domain, work, common, env_of=lambda h: envs[h.name])
    probes = {}
    try:
        probes["control"] = Probe(net, control, envs[control], args.domain, "features,twist,command", work / "c.json")
        probes["robot"] = Probe(net, robot, envs[robot], args.domain, "command", work / "r.json")
        deadline = time.monotonic() + args.startup_timeout
        while not probes["robot"].saw("first command"):
            ended = [n for n, L in graph.launchers.items() if L.proc.poll() is not None]
            if ended or time.monotonic() > deadline:
                raise RuntimeError(
                    f"{variant}: no joint command at the robot's probe within {args.startup_timeout:g} s "
                    f"(ended: {ended})\n{graph.tail()}"
                )
            time.sleep(0.05)
        time.sleep(args.warmup)
        load0, t0 = os.getloadavg()[0], time.time_ns()
        b0, d0 = net.link_bytes(robot), {h.name: net.net_counters(h) for h in hosts}
        time.sleep(args.seconds)
        t1, load1 = time.time_ns(), os.getloadavg()[0]
        b1, d1 = net.link_bytes(robot), {h.name: net.net_counters(h) for h in hosts}
        alive = all(L.proc.poll() is None for L in graph.launchers.values())
        time.sleep(0.3)  # the answers of the last frames
        seen = {role: p.result() for role, p in probes.items()}
    finally:
        for p in probes.values():
            if p.proc.poll() is None:
                p.result()
        graph.stop()
    if not alive:
        raise RuntimeError(f"{variant}: a launcher ended during the measurement (the row done?)\n{graph.tail()}")
    window = [s for s in seen["control"]["features"] if t0 <= s <= t1 - 200_000_000]
    return {
        "window": window,
        "seen": seen,
        "load": (load0, load1),
        "tx_bytes_per_s": (b1[1] - b0[1]) / ((t1 - t0) * 1e-9),
        "rcvbuf_drops": sum(d1[h]["udp_rcvbuf_errors"] - d0[h]["udp_rcvbuf_errors"] for h in d0),
    }


def summarise(rounds: list[dict]) -> dict:
    out = {name: [] for name, _, _ in INTERVALS}
    frames = answered = 0
    for r in rounds:
        seen = r["seen"]
        for stamp in r["window"]:
            frames += 1
            answered += stamp in seen["robot"]["command"]
            for name, a, b in INTERVALS:
                end = seen[b[0]][b[1]].get(stamp)
                start = stamp if a is None else seen[a[0]][a[1]].get(stamp)
                if end is not None and start is not None:
                    out[name].append((end - start) * 1e-9)
    loads = [x for r in rounds for x in r["load"]]
    return {
        "intervals": {name: percentile_summary(v) for name, v in out.items()},
        "frames": frames,
        "unanswered": frames - answered,
        "load": (min(loads), max(loads)),
        "tx_MB_s": sum(r["tx_bytes_per_s"] for r in rounds) / len(rounds) / 1e6,
        "rcvbuf_drops": sum(r["rcvbuf_drops"] for r in rounds),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=15.0, help="measured wall s per variant and round")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--warmup", type=float, default=3.0, help="s after the first command at the arm")
    ap.add_argument("--domain", type=int, default=93)
    ap.add_argument("--variants", default=",".join(DEFAULT_VARIANTS), help=f"of {', '.join(VARIANTS)}")
    ap.add_argument("--method", default="potential_field")
    ap.add_argument("--leaves", type=int, default=12)
    ap.add_argument("--first-leaf-x", type=float, default=0.5)
    ap.add_argument("--startup-timeout", type=float, default=90.0)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="launcher override (every host)")
    args = ap.parse_args(argv)
    variants = [v for v in args.variants.split(",") if v]
    unknown = set(variants) - set(VARIANTS)
    if unknown or not variants:
        ap.error(f"--variants: choose among {', '.join(VARIANTS)}")
    try:
        check_namespaces_allowed()
    except NamespacesNotAllowed as exc:
        print(f"network namespaces not allowed here: {exc}", file=sys.stderr)
        return 2
    work = Path(tempfile.mkdtemp(prefix="multi_host_latency_"))
    hosts2 = default_hosts()
    rounds: dict[str, list] = {v: [] for v in variants}
    with HostNetwork(hosts2) as net:
        print(
            "hosts: " + ", ".join(f"{h.name} {h.address} ({net.namespace(h)})" for h in hosts2) + f"; work {work}",
            flush=True,
        )
        for k in range(args.rounds):
            for v in variants:
                print(f"-- round {k + 1}/{args.rounds}: {v}, realtime, {args.seconds:g} s measured", flush=True)
                rounds[v].append(one_round(v, net, hosts2, args, work / f"r{k}_{v}"))
                n = len(rounds[v][-1]["window"])
                print(f"   {n} frames in the window", flush=True)
    results = {v: summarise(r) for v, r in rounds.items()}
    for v, res in results.items():
        print(
            f"== {v}: {res['frames']} frames, {res['unanswered']} without a command at the arm; the robot's eth0 "
            f"sent {res['tx_MB_s']:.1f} MB/s; {res['rcvbuf_drops']} UDP datagrams dropped for a full receive buffer "
            f"(both hosts); load average {res['load'][0]:.1f}-{res['load'][1]:.1f} "
            f"({os.cpu_count()} cores)"
        )
        for name, _, _ in INTERVALS:
            s = res["intervals"][name]
            print(
                f"  {name:27s} median {s['median_ms']:7.2f} ms   p99 {s['p99_ms']:7.2f} ms   "
                f"max {s['max_ms']:7.2f} ms   (n={s['n']})"
            )
    base = "one_host"
    if base in results:
        b = results[base]["intervals"]["stamp->command at the arm"]
        for v, res in results.items():
            if v == base:
                continue
            s = res["intervals"]["stamp->command at the arm"]
            print(
                f"image -> command at the arm, {v} / {base}: median {s['median_ms']:.2f} / {b['median_ms']:.2f} ms "
                f"= {s['median_ms'] / b['median_ms']:.2f}; p99 {s['p99_ms']:.2f} / {b['p99_ms']:.2f} ms = "
                f"{s['p99_ms'] / b['p99_ms']:.2f}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
