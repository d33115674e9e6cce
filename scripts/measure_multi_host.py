#!/usr/bin/env python3
"""Image -> joint command latency of the realtime graph with a host per arm against one host, in one run.

    scripts/run.sh python scripts/measure_multi_host.py [--layout arms|single] [--seconds 15] [--rounds 2]
        [--variants one_host,split_udp_only,split_shipped] [--domain 93] [--method potential_field]
        [--set KEY=VALUE ...]

Hosts are Linux network namespaces on a private subnet (spray_eval.multi_host: a bridge in a switch namespace,
veth pairs; run as root). The layout (default `arms`: the two-arm robot file, a robot host and a host per arm,
`multi_host.arm_hosts`; `single`: the single arm on a robot and a control host). The variants, alternated
`--rounds` times (A B C A B C: each round a fresh graph, so that the machine's drifting load weighs on all alike),
the same processes in each:
- one_host: the layout's whole graph under one launcher in one namespace, as on one computer (scripts/env.sh and
  the launcher's defaults: the shipped SHM+UDP profile, discovery_range LOCALHOST);
- split_udp_only: the layout's hosts, DDS over the veth with the UDP-only profile (discovery_range SUBNET, the
  other hosts as static_peers): every message between processes goes through a UDP socket, the frames through
  the network (the test's setting);
- split_shipped: the same hosts with the shipped profile (SHM between the processes of one host, UDP with 4 MiB
  socket buffers between the hosts: Fast DDS' shared-memory locators carry a host id made of the host's IPv4
  addresses, so SHM is not used between namespaces): what a real robot of several computers runs.
Realtime mode (the stamps are the wall clock at the image's instant; the namespaces share the machine's clock,
so times on two hosts compare exactly). Probes (`python -m spray_eval.multi_host probe`), raw subscriptions keyed
by the hand image's stamp, first DDS reception per stamp: on each host running a chain (one_host: the one host),
its arms' features, twist and joint command; on the host running the simulator every arm's joint command, where
the arm receives it. Printed per variant, over both arms' frames (and the median per arm): median, p99, max of
image stamp -> command at the arm (the figure), of its stages (stamp -> features: the frame's transport to the
extractor and the extraction; features -> twist; twist -> command; the command's way back to the robot host:
each probe's reception includes its own process' scheduling, so the stages are indicative, and one below zero
means the other host's probe was served first), the frames without an answer, the bytes the robot's eth0 sent
per second, the UDP datagrams the kernel dropped for a full socket receive buffer (/proc/net/snmp RcvbufErrors of
every namespace), the load average; then the ratios of the medians and p99s to one_host. The scenario: 12 leaves,
the first at 0.5 m (the planners busy most of the window, as scripts/measure_latency.py).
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
    SINGLE_ARM,
    Host,
    HostNetwork,
    MultiHostGraph,
    NamespacesNotAllowed,
    Probe,
    check_namespaces_allowed,
    host_env,
    launcher_env,
    layout_hosts,
    network_sets,
    profile_path,
)

VARIANTS = ("one_host", "split_udp_only", "split_shipped")
MAIN = "stamp->command at the arm"
INTERVALS = (  # (name, from (role, stage) or None for the stamp, to (role, stage)); role "chain": the arm's host
    (MAIN, None, ("robot", "command")),
    ("stamp->features", None, ("chain", "features")),
    ("features->twist", ("chain", "features"), ("chain", "twist")),
    ("twist->command", ("chain", "twist"), ("chain", "command")),
    ("command to the arm's host", ("chain", "command"), ("robot", "command")),
)


def namespace(arm: str) -> str:
    """The probe's key of an arm: its namespace without the slash ('' for the single arm)."""
    return "" if arm == SINGLE_ARM else arm


def variant_setup(variant: str, layout: list[Host], domain: int):
    """(hosts, {host: launcher env}, {host: launcher discovery options}, {host: probe env}, robot host name,
    {arm: the name of the host running its chain}) of a variant."""
    robot = next(h for h in layout if "simulator.enabled=false" not in h.launcher_sets)
    chains = {a: h.name for h in layout for a in h.arms}
    shipped = profile_path(SHIPPED_PROFILE_NAME)
    if variant == "one_host":
        one = Host(robot.name, robot.address, ())
        return (
            [one],
            {one.name: launcher_env(domain, shipped)},
            {one.name: network_sets(one, [one], "LOCALHOST", static_peers=False)},
            {one.name: host_env(one, [one], domain, shipped, "LOCALHOST", False)},
            one.name,
            dict.fromkeys(chains, one.name),
        )
    profile = shipped if variant == "split_shipped" else None
    return (
        layout,
        {h.name: launcher_env(domain, profile) for h in layout},
        {h.name: network_sets(h, layout) for h in layout},
        {h.name: host_env(h, layout, domain, profile) for h in layout},
        robot.name,
        chains,
    )


def one_round(variant: str, net: HostNetwork, layout: list[Host], common_sets, args, work: Path) -> dict:
    work.mkdir(parents=True, exist_ok=True)
    hosts, envs, nets, probe_envs, robot, chains = variant_setup(variant, layout, args.domain)
    scenario = work / "scenario.yaml"
    scenario.write_text(yaml.safe_dump({"row": {"first_leaf_x": args.first_leaf_x}}))
    common = [
        "mode=realtime",
        "record=false",
        f"method={args.method}",
        f"simulator.parameters.num_leaves={args.leaves}",
        f"simulator.parameters.scenario_file={scenario}",
        *common_sets,
        *args.set,
    ]
    graph = MultiHostGraph(
        hosts, net, args.domain, work, common, env_of=lambda h: envs[h.name], network_of=lambda h: nets[h.name]
    )
    arms = list(chains)
    probes: dict[str, Probe] = {}
    try:
        for h in layout:  # a probe per chain host of the layout, where its chain runs (one_host: the one host)
            if h.arms:
                on, own = chains[h.arms[0]], [namespace(a) for a in h.arms]
                probes[h.name] = Probe(
                    net, on, probe_envs[on], args.domain, "features,twist,command", work / f"{h.name}.json", own
                )
        probes["robot"] = Probe(
            net, robot, probe_envs[robot], args.domain, "command", work / "robot.json", [namespace(a) for a in arms]
        )
        deadline = time.monotonic() + args.startup_timeout
        while not all(probes["robot"].saw(f"first {namespace(a)}/command") for a in arms):
            ended = [n for n, L in graph.launchers.items() if L.proc.poll() is not None]
            if ended or time.monotonic() > deadline:
                raise RuntimeError(
                    f"{variant}: not every arm's joint command at the robot's probe within {args.startup_timeout:g} "
                    f"s (ended: {ended})\n{graph.tail()}"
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
    # per arm: {role: {stage: {stamp: reception ns}}}, role "chain" the probe of the arm's chain host
    layout_chain = {a: h.name for h in layout for a in h.arms}
    per_arm = {
        a: {"chain": seen[layout_chain[a]][namespace(a)], "robot": seen["robot"][namespace(a)]} for a in arms
    }  # fmt: skip
    windows = {a: [s for s in per_arm[a]["chain"]["features"] if t0 <= s <= t1 - 200_000_000] for a in arms}
    return {
        "windows": windows,
        "seen": per_arm,
        "load": (load0, load1),
        "tx_bytes_per_s": (b1[1] - b0[1]) / ((t1 - t0) * 1e-9),
        "rcvbuf_drops": sum(d1[h]["udp_rcvbuf_errors"] - d0[h]["udp_rcvbuf_errors"] for h in d0),
    }


def summarise(rounds: list[dict]) -> dict:
    out = {name: [] for name, _, _ in INTERVALS}
    by_arm: dict[str, list] = {}
    frames = answered = 0
    for r in rounds:
        for arm, window in r["windows"].items():
            seen = r["seen"][arm]
            for stamp in window:
                frames += 1
                answered += stamp in seen["robot"]["command"]
                for name, a, b in INTERVALS:
                    end = seen[b[0]][b[1]].get(stamp)
                    start = stamp if a is None else seen[a[0]][a[1]].get(stamp)
                    if end is not None and start is not None:
                        out[name].append((end - start) * 1e-9)
                        if name == MAIN:
                            by_arm.setdefault(arm, []).append((end - start) * 1e-9)
    loads = [x for r in rounds for x in r["load"]]
    return {
        "intervals": {name: percentile_summary(v) for name, v in out.items()},
        "by_arm": {a: percentile_summary(v) for a, v in by_arm.items()},
        "frames": frames,
        "unanswered": frames - answered,
        "load": (min(loads), max(loads)),
        "tx_MB_s": sum(r["tx_bytes_per_s"] for r in rounds) / len(rounds) / 1e6,
        "rcvbuf_drops": sum(r["rcvbuf_drops"] for r in rounds),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--layout", choices=("arms", "single"), default="arms")
    ap.add_argument("--seconds", type=float, default=15.0, help="measured wall s per variant and round")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--warmup", type=float, default=3.0, help="s after every arm's first command at the arm")
    ap.add_argument("--domain", type=int, default=93)
    ap.add_argument("--variants", default=",".join(VARIANTS), help=f"of {', '.join(VARIANTS)}")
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
    layout, common_sets = layout_hosts(args.layout)
    rounds: dict[str, list] = {v: [] for v in variants}
    with HostNetwork(layout) as net:
        print(
            f"layout {args.layout}: "
            + ", ".join(f"{h.name} {h.address} ({net.namespace(h)})" for h in layout)
            + f"; work {work}",
            flush=True,
        )
        for k in range(args.rounds):
            for v in variants:
                print(f"-- round {k + 1}/{args.rounds}: {v}, realtime, {args.seconds:g} s measured", flush=True)
                rounds[v].append(one_round(v, net, layout, common_sets, args, work / f"r{k}_{v}"))
                n = sum(len(w) for w in rounds[v][-1]["windows"].values())
                print(f"   {n} frames in the window (every arm)", flush=True)
    results = {v: summarise(r) for v, r in rounds.items()}
    for v, res in results.items():
        print(
            f"== {v}: {res['frames']} frames, {res['unanswered']} without a command at the arm; the robot's eth0 "
            f"sent {res['tx_MB_s']:.1f} MB/s; {res['rcvbuf_drops']} UDP datagrams dropped for a full receive buffer "
            f"(every host); load average {res['load'][0]:.1f}-{res['load'][1]:.1f} ({os.cpu_count()} cores)"
        )
        for name, _, _ in INTERVALS:
            s = res["intervals"][name]
            print(
                f"  {name:27s} median {s['median_ms']:7.2f} ms   p99 {s['p99_ms']:7.2f} ms   "
                f"max {s['max_ms']:7.2f} ms   (n={s['n']})"
            )
        print(
            "  image -> command per arm: "
            + "; ".join(f"{a} median {s['median_ms']:.2f} p99 {s['p99_ms']:.2f} ms" for a, s in res["by_arm"].items())
        )
    base = "one_host"
    if base in results:
        b = results[base]["intervals"][MAIN]
        for v, res in results.items():
            if v == base:
                continue
            s = res["intervals"][MAIN]
            print(
                f"image -> command at the arm, {v} / {base}: median {s['median_ms']:.2f} / {b['median_ms']:.2f} ms "
                f"= {s['median_ms'] / b['median_ms']:.2f}; p99 {s['p99_ms']:.2f} / {b['p99_ms']:.2f} ms = "
                f"{s['p99_ms'] / b['p99_ms']:.2f}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
