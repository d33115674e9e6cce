"""The shipped graph spread over several computers, each a Linux network namespace, talking DDS over UDP.

    python -m spray_eval.multi_host [--layout arms|single] [--domain 92] [--out DIR]   # a short spray across hosts
    python -m spray_eval.multi_host sets arm_rear --peers 192.168.10.1,192.168.10.2   # a real computer's options

A *host* is a network namespace of its own (`spray<pid>_<name>`) with `lo` and one `eth0`, the end of a veth pair
whose other end is a port of a Linux bridge in one more namespace, the *switch* (`spray<pid>_switch`): a private
subnet (10.213.<k>.0/24) with a multicast route (224.0.0.0/4 via eth0, for DDS' discovery) that exists only in
the namespaces this module created. Nothing is added to the machine's own namespace but the namespaces' names
(/run/netns); every interface is created inside them (`ip -n <switch> link add ... peer ... netns <host>`), and
deleting the namespaces removes everything (`HostNetwork` is a context manager; namespaces of this module's
naming left by a killed process, whose pid is gone, are removed at the next start).

Each host runs one launcher (scripts/launch.py, through `spray_eval.faults.Launcher`) under
`ip netns exec <namespace>`, as on a computer of a multi-computer robot: the environment scripts/env.sh gives
(`launcher_env`: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, no ROS_STATIC_PEERS) but the Fast DDS profile, and the
launcher settings `discovery_range=SUBNET` and `static_peers=[<the other hosts' addresses>]` (`network_sets`),
from which the launcher sets ROS_AUTOMATIC_DISCOVERY_RANGE and ROS_STATIC_PEERS of every node. The profile is
spray_core's UDP-only one (config/fastdds_udp_profile.xml) because the namespaces share /dev/shm: no
shared-memory path may exist between the "hosts", whatever Fast DDS decides (it does not use SHM between them, as
measured: its SHM locators carry a host id made of the IPv4 addresses, which differ; docs/MULTI_HOST.md), so the
frames must cross the network under test. `shm_mappings` lists the Fast DDS shared-memory files each process maps
(none may appear), the arm hosts' eth0 byte counters show the hand frames crossing the veth, and every node's
/proc/<pid>/environ shows the discovery range and peers the settings gave it.

The layouts (docs/MULTI_HOST.md says why):
- `arm_hosts()`, a host per arm (the two-arm robot file, spray_core/robot_two_arms.yaml): `robot` runs the
  simulator (on a real robot: the arms' controllers and the cameras), the state publisher, the scene localizer and
  the crop scheduler (they serve every arm: the scene camera's 37.6 MB/s stay on the robot, only crops leave it),
  the recorder and the live view (where the cameras are; each when its setting, record or live_view, says so),
  the evaluator (simulation only) and no arm's chain (`local_arms=[]`); `arm_front` and `arm_rear` each run their
  arm's chain (the per_arm nodes: driver, planner, moment extractor in one container; `local_arms=[<arm>]`) and an
  arm guard (`--arm-namespaces`: it stops that arm, the other's chain lives on on its own host, and the crop
  scheduler gives the dead arm's crops to the other), triggered by that host's launcher when its chain dies;
- `default_hosts()`, the single-arm graph on a robot and a control computer (the robot computer as above but the
  scene localizer; the control computer: the arm guard, the chain and the scene localizer).
A host is `Host(name, address, launcher_sets, arms)`; `hosts_for` builds any other split.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from spray_core.ros.process import child_env
from spray_eval.faults import ROOT, Launcher

SUBNET_PREFIX = "10.213"
PREFIX = "spray"  # namespaces: spray<pid>_<host name>
SWITCH = "switch"
UDP_PROFILE_NAME = "fastdds_udp_profile.xml"
SHIPPED_PROFILE_NAME = "fastdds_profile.xml"
SINGLE_ARM = "arm"  # the single arm's name in results (its leaves carry no "arm" key)
TWO_ARMS_FILE = "robot_two_arms.yaml"
TWO_ARMS = ("arm_front", "arm_rear")
# the single-arm split: the robot computer's nodes (the rest but the serial device: the control computer's); the
# recorder and the live view where the cameras are (each runs when its setting, record or live_view, says so)
ROBOT_NODES = ("simulator", "state_publisher", "evaluator", "recorder", "live_view")
# a host per arm: the robot computer's nodes (every arm's chain and guard on the arm's host)
ROBOT_NODES_ARMS = (*ROBOT_NODES, "scene_localizer", "crop_scheduler")
HAND_FRAME_BYTES = 640 * 480 * 3
SHM_PATTERN = re.compile(r"/dev/shm/(\S*(fastrtps|fastdds|fast_datasharing)\S*)")


class NamespacesNotAllowed(RuntimeError):
    """This machine (or this user) may not create network namespaces: no `ip`, no CAP_SYS_ADMIN, a container
    without /run/netns mounts, ..."""


@dataclass(frozen=True)
class Host:
    """A computer of the robot: a network namespace with `address` on the private subnet, running one launcher
    with `launcher_sets` (scripts/launch.py --set options, e.g. "planner.enabled=false"); `arms`: the arms whose
    control chains it runs ("arm": the single arm)."""

    name: str
    address: str
    launcher_sets: tuple[str, ...] = ()
    arms: tuple[str, ...] = ()


def profile_path(name: str) -> Path:
    """spray_core's Fast DDS profile `name` (the source tree's, else the installed one)."""
    for path in (
        ROOT / "src" / "spray_core" / "config" / name,
        ROOT / "ros2_ws" / "install" / "spray_core" / "share" / "spray_core" / "config" / name,
    ):
        if path.is_file():
            return path
    raise FileNotFoundError(f"Fast DDS profile {name} not found under {ROOT}")


def graph_nodes(graph_file: Path | None = None) -> dict[str, bool]:
    """{node name: per_arm} of every node of the graph file (default: the shipped spray_run.yaml), enabled or not."""
    from spray_launch.cli import DEFAULT_GRAPH, find_graph
    from spray_launch.graph import load_graph_file

    raw = load_graph_file(graph_file or find_graph(DEFAULT_GRAPH))
    return {n["name"]: bool(n.get("per_arm", False)) for n in raw.get("nodes", [])}


def graph_node_names(graph_file: Path | None = None) -> list[str]:
    """The names of every node of the graph file (default: the shipped spray_run.yaml), enabled or not."""
    return list(graph_nodes(graph_file))


def subnet_for(pid: int | None = None) -> str:
    """'10.213.<k>' with k from the pid (1..250): two runs at once get different subnets (they could share one:
    the namespaces are apart, but distinct subnets read better in their logs)."""
    return f"{SUBNET_PREFIX}.{(pid if pid is not None else os.getpid()) % 250 + 1}"


def hosts_for(
    assignment: dict[str, Sequence[str]],
    subnet: str | None = None,
    nodes=None,
    extra_sets: dict[str, Sequence[str]] | None = None,
    arms: dict[str, Sequence[str]] | None = None,
    by_local_arms: Sequence[str] = (),
) -> list[Host]:
    """One Host per entry of {host name: node names it runs}, addresses <subnet>.1, .2, ... in order; every node
    of the graph (`nodes`, default: the shipped graph's) that a host does not run is disabled there, so a node
    named by no host runs nowhere, but those of `by_local_arms` (per_arm nodes whose
    copies the launcher setting local_arms picks, in `extra_sets`). `extra_sets`: more launcher options per host;
    `arms`: the arms whose chains each host runs."""
    subnet = subnet or subnet_for()
    nodes = list(nodes) if nodes is not None else graph_node_names()
    unknown = sorted({n for names in assignment.values() for n in names} - set(nodes))
    if unknown:
        raise ValueError(f"nodes {unknown} are not in the graph (its nodes: {nodes})")
    return [
        Host(
            name,
            f"{subnet}.{i + 1}",
            (
                *(extra_sets or {}).get(name, ()),
                *(f"{n}.enabled=false" for n in nodes if n not in runs and n not in by_local_arms),
            ),
            tuple((arms or {}).get(name, ())),
        )
        for i, (name, runs) in enumerate(assignment.items())
    ]


def default_hosts(subnet: str | None = None, nodes=None) -> list[Host]:
    """The single-arm graph as a robot computer and a control computer (module docstring)."""
    nodes = list(nodes) if nodes is not None else graph_node_names()
    robot = [n for n in ROBOT_NODES if n in nodes]
    control = [n for n in nodes if n not in ROBOT_NODES and n != "serial_device"]
    return hosts_for({"robot": robot, "control": control}, subnet, nodes, arms={"control": (SINGLE_ARM,)})


def arm_hosts(arms: Sequence[str] = TWO_ARMS, subnet: str | None = None, nodes=None) -> list[Host]:
    """A robot host and a host per arm (module docstring), for the launcher setting
    robot_geometry=<a file with these arms> on every host (`layout_sets`). `nodes`: {name: per_arm} (default: the
    shipped graph's). Every per_arm node of an arm runs on the arm's host only (`local_arms`), every other node on
    the robot host but the arm guard (on each arm host)."""
    nodes = dict(nodes) if nodes is not None else graph_nodes()
    shared = [n for n, per_arm in nodes.items() if not per_arm]
    robot = [n for n in ROBOT_NODES_ARMS if n in shared]
    on_arm = [n for n, per_arm in nodes.items() if per_arm or n == "arm_guard"]
    assignment = {"robot": robot, **{a: on_arm for a in arms}}
    local = {"robot": ["local_arms=[]"], **{a: [f"local_arms=[{a}]"] for a in arms}}
    per_arm = [n for n, p in nodes.items() if p]
    return hosts_for(assignment, subnet, list(nodes), local, {a: (a,) for a in arms}, per_arm)


def layout_hosts(layout: str, subnet: str | None = None) -> tuple[list[Host], list[str]]:
    """(hosts, launcher options common to every host) of a layout: "arms" (`arm_hosts`, the two-arm robot file)
    or "single" (`default_hosts`, the single arm)."""
    if layout == "arms":
        return arm_hosts(TWO_ARMS, subnet), [f"robot_geometry={TWO_ARMS_FILE}"]
    if layout == "single":
        return default_hosts(subnet), []
    raise ValueError(f"layout {layout!r}: arms or single")


def peers_of(host: Host, hosts: Sequence[Host]) -> list[str]:
    """The other hosts' addresses."""
    return [h.address for h in hosts if h.name != host.name and h.address != host.address]


def network_sets(host: Host, hosts: Sequence[Host], discovery: str = "SUBNET", static_peers: bool = True) -> list[str]:
    """The launcher options of `host`'s DDS discovery: `discovery_range=<discovery>` and `static_peers=[the other
    hosts' addresses]` (`[]` when `static_peers` is false: discovery by multicast alone); the launcher sets every
    node's ROS_AUTOMATIC_DISCOVERY_RANGE and ROS_STATIC_PEERS from them."""
    peers = peers_of(host, hosts) if static_peers else []
    return [f"discovery_range={discovery}", f"static_peers=[{', '.join(peers)}]"]


def launcher_env(domain: int, profile: Path | None = None) -> dict:
    """The environment of a host's launcher: what scripts/env.sh gives a computer (the domain,
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, no static peers) with `profile` (default the UDP-only one) as
    FASTRTPS_DEFAULT_PROFILES_FILE. The nodes' discovery comes from the launcher settings (`network_sets`)."""
    return child_env(
        domain,
        localhost=True,
        FASTRTPS_DEFAULT_PROFILES_FILE=str(Path(profile or profile_path(UDP_PROFILE_NAME)).resolve()),
        ROS_STATIC_PEERS=None,
        ROS_LOCALHOST_ONLY=None,
    )


def host_env(
    host: Host,
    hosts: Sequence[Host],
    domain: int,
    profile: Path | None = None,
    discovery: str = "SUBNET",
    static_peers: bool = True,
) -> dict:
    """The environment of a ROS process started on `host` outside its launcher (a probe), as the launcher gives its
    nodes: `discovery` as ROS_AUTOMATIC_DISCOVERY_RANGE, the other hosts as ROS_STATIC_PEERS (unless
    `static_peers` is false), `profile` (default the UDP-only one)."""
    peers = peers_of(host, hosts)
    return child_env(
        domain,
        localhost=False,
        ROS_AUTOMATIC_DISCOVERY_RANGE=discovery,
        FASTRTPS_DEFAULT_PROFILES_FILE=str(Path(profile or profile_path(UDP_PROFILE_NAME)).resolve()),
        ROS_STATIC_PEERS=";".join(peers) if static_peers and peers else None,
        ROS_LOCALHOST_ONLY=None,
    )


# --------------------------------------------------------------------------------------------- namespaces
def _ip(*args: str, check: bool = True, timeout: float = 10.0) -> subprocess.CompletedProcess:
    r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)
    if check and r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {(r.stderr or r.stdout).strip()}")
    return r


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def list_namespaces() -> list[str]:
    """The named network namespaces (/run/netns), without asking `ip` (whose listing errs on stale entries)."""
    try:
        return sorted(p.name for p in Path("/run/netns").iterdir())
    except OSError:
        return []


def remove_stale_namespaces(log=None) -> list[str]:
    """Namespaces of this module's naming (spray<pid>_...) whose process is gone (a killed test): deleted."""
    removed = []
    for name in list_namespaces():
        m = re.fullmatch(rf"{PREFIX}(\d+)_\w+", name)
        if m and not _pid_alive(int(m.group(1))):
            if _ip("netns", "delete", name, check=False).returncode == 0:
                removed.append(name)
    if removed and log:
        log(f"removed {len(removed)} network namespace(s) left by dead processes: {', '.join(removed)}")
    return removed


def check_namespaces_allowed() -> None:
    """Raises NamespacesNotAllowed (with the reason) unless this process can create a network namespace."""
    if shutil.which("ip") is None:
        raise NamespacesNotAllowed("the `ip` command (iproute2) is not installed")
    probe = f"{PREFIX}{os.getpid()}_probe"
    r = _ip("netns", "add", probe, check=False)
    if r.returncode != 0:
        raise NamespacesNotAllowed(f"`ip netns add` failed: {(r.stderr or r.stdout).strip()} (uid {os.getuid()})")
    try:
        r2 = _ip("-n", probe, "link", "add", "name", "probe0", "type", "veth", "peer", "name", "probe1", check=False)
        if r2.returncode != 0:
            raise NamespacesNotAllowed(f"no veth pair in a namespace: {(r2.stderr or r2.stdout).strip()}")
        r3 = subprocess.run(["ip", "netns", "exec", probe, "true"], capture_output=True, text=True, timeout=10)
        if r3.returncode != 0:
            raise NamespacesNotAllowed(f"`ip netns exec` failed: {(r3.stderr or r3.stdout).strip()}")
    finally:
        _ip("netns", "delete", probe, check=False)


class HostNetwork:
    """The hosts' namespaces on a private subnet through a bridge in a switch namespace (module docstring).

    with HostNetwork(hosts) as net:
        subprocess.Popen([*net.prefix(host), "python", ...])
    """

    def __init__(self, hosts: Sequence[Host], tag: str | None = None, mtu: int = 1500, multicast: bool = True):
        names = [h.name for h in hosts]
        if len(set(names)) != len(names) or SWITCH in names:
            raise ValueError(f"host names must be distinct and not {SWITCH!r}: {names}")
        for h in hosts:
            if not re.fullmatch(r"[A-Za-z0-9_]{1,12}", h.name):
                raise ValueError(f"host name {h.name!r}: 1-12 letters, digits or _ (it names a namespace and a port)")
        self.hosts = list(hosts)
        self.tag = tag or f"{PREFIX}{os.getpid()}"
        self.mtu = mtu
        # False: the switch forwards no multicast (a network that does not carry it, as many Wi-Fi access points):
        # discovery between hosts then rests on ROS_STATIC_PEERS alone; multicast within a host still loops back
        self.multicast = multicast
        self.created: list[str] = []

    def namespace(self, host: Host | str) -> str:
        return f"{self.tag}_{host if isinstance(host, str) else host.name}"

    def prefix(self, host: Host | str) -> list[str]:
        """The command prefix that runs a program on `host`."""
        return ["ip", "netns", "exec", self.namespace(host)]

    def _add(self, name: str) -> None:
        r = _ip("netns", "add", name, check=False)
        if r.returncode != 0:
            raise NamespacesNotAllowed(f"`ip netns add {name}` failed: {(r.stderr or r.stdout).strip()}")
        self.created.append(name)

    def create(self) -> HostNetwork:
        if shutil.which("ip") is None:
            raise NamespacesNotAllowed("the `ip` command (iproute2) is not installed")
        remove_stale_namespaces()
        try:
            sw = self.namespace(SWITCH)
            self._add(sw)
            _ip("-n", sw, "link", "set", "lo", "up")
            # multicast snooping off: the bridge floods DDS' discovery multicast to every port, as a plain switch
            _ip("-n", sw, "link", "add", "br0", "type", "bridge", "mcast_snooping", "0")
            _ip("-n", sw, "link", "set", "br0", "up")
            for i, h in enumerate(self.hosts):
                ns = self.namespace(h)
                self._add(ns)
                port = f"p{i}_{h.name}"[:15]
                _ip("-n", sw, "link", "add", "name", port, "mtu", str(self.mtu), "type", "veth",
                    "peer", "name", "eth0", "mtu", str(self.mtu), "netns", ns)  # fmt: skip
                _ip("-n", sw, "link", "set", port, "master", "br0")
                _ip("-n", sw, "link", "set", port, "up")
                _ip("-n", ns, "link", "set", "lo", "up")
                _ip("-n", ns, "addr", "add", f"{h.address}/24", "dev", "eth0")
                _ip("-n", ns, "link", "set", "eth0", "up")
                _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", "eth0")
                if not self.multicast:
                    self._drop_multicast(sw, port)
            self._wait_reachable()
        except BaseException:
            self.delete()
            raise
        return self

    @staticmethod
    def _drop_multicast(ns: str, port: str) -> None:
        """The switch forwards no multicast out of `port` (the bridge port's mcast_flood off: with snooping off,
        every multicast group is "unknown" and flooded only to ports that allow it)."""
        _ip("-n", ns, "link", "set", "dev", port, "type", "bridge_slave", "mcast_flood", "off")

    def _wait_reachable(self, timeout: float = 5.0) -> None:
        """A UDP datagram from the first host reaches every other one across the bridge (its ports forward at
        once: no STP; IPv4 has no duplicate-address wait), or RuntimeError."""
        recv = (
            "import socket,sys\n"
            "s=socket.socket(socket.AF_INET,socket.SOCK_DGRAM);s.settimeout(float(sys.argv[2]))\n"
            "s.bind((sys.argv[1],47123));print(s.recvfrom(16)[1][0],flush=True)\n"
        )
        send = (
            "import socket,sys,time\n"
            "s=socket.socket(socket.AF_INET,socket.SOCK_DGRAM)\n"
            "for _ in range(100):\n    s.sendto(b'x',(sys.argv[1],47123));time.sleep(0.05)\n"
        )
        first = self.hosts[0]
        for h in self.hosts[1:]:
            rx = subprocess.Popen(
                [*self.prefix(h), sys.executable, "-c", recv, h.address, str(timeout)],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            tx = subprocess.Popen(
                [*self.prefix(first), sys.executable, "-c", send, h.address],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            try:
                out, err = rx.communicate(timeout=timeout + 5)
            except subprocess.TimeoutExpired:
                rx.kill()
                out, err = rx.communicate()
            finally:
                tx.kill()
                tx.wait()
            if first.address not in out:
                raise RuntimeError(f"host {h.name} ({h.address}) not reachable from {first.name}: {err.strip()}")

    def link_bytes(self, host: Host | str) -> tuple[int, int]:
        """(received, sent) bytes of the host's eth0 so far."""
        r = _ip("-n", self.namespace(host), "-s", "-j", "link", "show", "eth0")
        stats = json.loads(r.stdout)[0]["stats64"]
        return int(stats["rx"]["bytes"]), int(stats["tx"]["bytes"])

    def net_counters(self, host: Host | str) -> dict[str, int]:
        """The host's kernel counters of lost datagrams so far (/proc/net/snmp, per namespace): Udp RcvbufErrors
        (a datagram dropped because the socket's receive buffer was full), Udp InErrors, Ip ReasmFails (a
        datagram whose fragments could not be reassembled)."""
        r = subprocess.run(
            [*self.prefix(host), "cat", "/proc/net/snmp"], capture_output=True, text=True, timeout=10, check=True
        )
        rows: dict[str, dict[str, int]] = {}
        lines = r.stdout.splitlines()
        for head, values in zip(lines[::2], lines[1::2], strict=False):
            proto, names = head.split(":")[0], head.split(":")[1].split()
            rows[proto] = dict(zip(names, map(int, values.split(":")[1].split()), strict=False))
        udp, ip = rows.get("Udp", {}), rows.get("Ip", {})
        return {
            "udp_rcvbuf_errors": udp.get("RcvbufErrors", 0),
            "udp_in_errors": udp.get("InErrors", 0),
            "ip_reasm_fails": ip.get("ReasmFails", 0),
        }

    def delete(self) -> list[str]:
        """Deletes the namespaces it created (their interfaces go with them); returns any that would not go."""
        left = []
        for name in reversed(self.created):
            r = _ip("netns", "delete", name, check=False)
            if r.returncode != 0 and name in list_namespaces():
                left.append(f"{name}: {(r.stderr or r.stdout).strip()}")
        self.created = [n for n in self.created if n in list_namespaces()]
        return left

    def __enter__(self) -> HostNetwork:
        return self.create()

    def __exit__(self, *exc) -> None:
        left = self.delete()
        if left:
            print("multi_host: could not delete " + "; ".join(left), file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------------- processes
def descendants(pids: Iterable[int]) -> set[int]:
    """The pids below `pids` (and themselves), from /proc."""
    parents = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
                parents[int(entry.name)] = int(stat[stat.rindex(")") + 2 :].split()[1])
            except (OSError, ValueError, IndexError):
                continue
    found = {p for p in pids if p in parents}
    frontier = list(found)
    while frontier:
        parent = frontier.pop()
        for child, ppid in parents.items():
            if ppid == parent and child not in found:
                found.add(child)
                frontier.append(child)
    return found


def shm_mappings(pids: Iterable[int]) -> dict[int, set[str]]:
    """{pid: the Fast DDS shared-memory files (/dev/shm/fastrtps_*, fast_datasharing_*, sem.fastrtps_*) it has
    mapped or open}, for the processes that have any."""
    out: dict[int, set[str]] = {}
    for pid in pids:
        found = set()
        try:
            for line in Path(f"/proc/{pid}/maps").read_text().splitlines():
                m = SHM_PATTERN.search(line)
                if m:
                    found.add(m.group(1))
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                try:
                    m = SHM_PATTERN.search(os.readlink(fd))
                except OSError:
                    continue
                if m:
                    found.add(m.group(1))
        except OSError:  # gone, or not ours to read
            continue
        if found:
            out[pid] = found
    return out


def environ_value(pid: int, key: str) -> str | None:
    """The value of `key` in the environment process `pid` started with (None: unset or unreadable)."""
    try:
        for item in Path(f"/proc/{pid}/environ").read_bytes().split(b"\0"):
            k, _, v = item.partition(b"=")
            if k.decode(errors="replace") == key:
                return v.decode(errors="replace")
    except OSError:
        pass
    return None


def process_name(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()[:100]
    except OSError:
        return "?"


class MultiHostGraph:
    """One launcher per host, each in its namespace with its host's environment (`env_of`, default
    `launcher_env`) and discovery settings (`network_of`, default `network_sets`); stopped in reverse order."""

    def __init__(
        self,
        hosts: Sequence[Host],
        net: HostNetwork,
        domain: int,
        work_dir: Path,
        common_sets: Sequence[str] = (),
        host_sets: dict[str, Sequence[str]] | None = None,
        env_of=None,
        network_of=None,
    ):
        self.hosts, self.net, self.launchers = list(hosts), net, {}
        self.log_dirs = {h.name: work_dir / h.name for h in self.hosts}
        env_of = env_of or (lambda h: launcher_env(domain))
        network_of = network_of or (lambda h: network_sets(h, hosts))
        try:
            for h in self.hosts:
                sets = [*common_sets, *h.launcher_sets, *network_of(h), *(host_sets or {}).get(h.name, ())]
                self.launchers[h.name] = Launcher(
                    sets, domain, self.log_dirs[h.name], env=env_of(h), prefix=net.prefix(h)
                )
        except BaseException:
            self.stop()
            raise

    def run_dir(self, host: str) -> Path | None:
        """The run directory of `host`'s launcher (<work>/<host>/<date-time>_...), once it made one."""
        found = sorted(p for p in self.log_dirs[host].glob("*") if p.is_dir())
        return found[-1] if found else None

    def pids(self) -> set[int]:
        """The launchers' processes and everything below them."""
        return descendants(L.proc.pid for L in self.launchers.values() if L.proc.poll() is None)

    def pids_by_host(self) -> dict[str, set[int]]:
        return {
            name: descendants([L.proc.pid]) if L.proc.poll() is None else set() for name, L in self.launchers.items()
        }

    def tail(self, n: int = 30) -> str:
        return "".join(f"--- {name} ---\n" + "".join(L.lines[-n:]) for name, L in self.launchers.items())

    def stop(self) -> None:
        for L in reversed(list(self.launchers.values())):
            L.stop()


# --------------------------------------------------------------------------------------------- the spray
@dataclass(frozen=True)
class Row:
    """A short row: `leaves` leaves, the platform at a constant `speed` (m/s), the first leaf at `first_leaf_x`
    (None: the default scenario's), the scenario's `seed`."""

    leaves: int
    speed: float
    first_leaf_x: float | None = None
    seed: int = 1


SHORT_ROW = Row(3, 0.15, 0.7)  # the faults harness' row: one arm sprays all three
# tests/integration/test_spray_run.py's two-arm row: at 0.45 m/s the front arm alone cannot keep up, both spray
TWO_ARM_ROW = Row(6, 0.45)
ROWS = {"single": SHORT_ROW, "arms": TWO_ARM_ROW}


def short_scenario(path: Path, row: Row = SHORT_ROW) -> Path:
    """`row` as a scenario file (a partial scenario: the simulator merges it over its default)."""
    scenario: dict = {
        "row": {"num_leaves": row.leaves},
        "platform": {"speed_profile": {"type": "constant", "speed": float(row.speed)}},
    }
    if row.first_leaf_x is not None:
        scenario["row"]["first_leaf_x"] = float(row.first_leaf_x)
    path.write_text(yaml.safe_dump(scenario))
    return path


def sprayed_by_arm(results: dict, default_arm: str = SINGLE_ARM) -> dict[str, int]:
    """{arm: leaves it sprayed effectively} from the evaluator's results.json (a leaf without an "arm" key is the
    single arm's, `default_arm`, unless the results have several arms: then it is no arm's, a leaf not sprayed);
    an arm with none is listed with 0 when its leaves name it or the results have its document."""
    out: dict[str, int] = dict.fromkeys(results.get("arms") or {}, 0)
    for lf in results.get("leaves", []):
        if not lf.get("arm") and results.get("arms"):
            continue
        arm = str(lf.get("arm") or default_arm)
        out[arm] = out.get(arm, 0) + (1 if lf.get("effective") else 0)
    return out


def arm_documents(results: dict) -> dict[str, dict]:
    """{arm: its own results document} (results.json `arms`; one arm: the document itself)."""
    return dict(results.get("arms") or {}) or ({SINGLE_ARM: results} if results else {})


def safety_problems(results: dict) -> list[str]:
    """The safety figures of tests/integration/test_spray_run.py's assert_safe, per arm: the nozzle never open
    without a tracked target, no true joint sample past its range; the simulator's: no joint on its hard stop, no
    stale command executed or refused."""
    out = []
    for arm, doc in arm_documents(results).items():
        if doc.get("nozzle_open_without_target", 0) != 0:
            out.append(f"{arm}: nozzle open without a target {doc['nozzle_open_without_target']} times")
        if doc.get("joint_samples_out_of_range", 0) != 0:
            out.append(f"{arm}: {doc['joint_samples_out_of_range']} joint samples past the range")
    status = results.get("simulator_status", {})
    for key in ("joint_limit_hits", "stale_commands", "stale_commands_refused"):
        if results and status.get(key) != 0:
            out.append(f"simulator {key} {status.get(key)}")
    return out


@dataclass
class SprayAcrossHosts:
    hosts: list
    robot: str  # the host running the simulator
    results: dict
    results_path: Path | None
    wall_s: float
    robot_exit: int | None
    link_bytes: dict  # host -> (rx, tx) bytes of its eth0 over the run
    drops: dict  # host -> HostNetwork.net_counters over the run (datagrams the kernel dropped)
    shm: dict  # host -> {pid: (command line, {Fast DDS shm files it mapped})}, processes that mapped any
    pids_checked: int
    hand_frames: int  # frames of each hand camera (the simulator's count: one per arm per frame period)
    udp_only: bool  # the UDP-only profile: no process may map Fast DDS shared memory at all
    # host -> {(ROS_AUTOMATIC_DISCOVERY_RANGE, ROS_STATIC_PEERS): processes below its launcher with them}
    node_env: dict = field(default_factory=dict)
    expected_env: dict = field(default_factory=dict)  # host -> the (range, peers) its nodes must have
    guards: dict = field(default_factory=dict)  # host -> its arm guard's ready line ('' when none)
    notes: list = field(default_factory=list)

    @property
    def sprayed(self) -> dict[str, int]:
        return sprayed_by_arm(self.results)

    @property
    def arms(self) -> list[str]:
        """The arms whose chains the hosts ran."""
        return [a for h in self.hosts for a in h.arms]

    def shm_files(self, host: str) -> set[str]:
        return {f for _, files in self.shm.get(host, {}).values() for f in files}

    @property
    def shared_across_hosts(self) -> set[str]:
        """Fast DDS shared-memory files mapped by processes of two hosts or more: a path between hosts that does
        not go through the network."""
        seen: dict[str, int] = {}
        for host in self.shm:
            for f in self.shm_files(host):
                seen[f] = seen.get(f, 0) + 1
        return {f for f, n in seen.items() if n > 1}

    def problems(self) -> list[str]:
        """What breaks the multi-host requirements ([] when none): every arm sprayed at least one leaf
        effectively; the safety figures (`safety_problems`); no Fast DDS shared memory between hosts (with the
        UDP-only profile: none at all); each arm's hand frames crossed its host's eth0; every node ran with the
        discovery range and static peers its launcher's settings gave; each host running a chain ran an arm
        guard that stops the arms of that host, and no other host's."""
        out = []
        if not self.results:
            out.append("no results.json from the evaluator")
        for arm in self.arms:
            if self.sprayed.get(arm, 0) < 1:
                out.append(f"{arm} sprayed no leaf effectively ({self.sprayed})")
        out += safety_problems(self.results)
        if self.shared_across_hosts:
            out.append(f"Fast DDS shared memory mapped on several hosts: {sorted(self.shared_across_hosts)[:4]}")
        if self.udp_only and any(self.shm.values()):
            out.append(
                "Fast DDS shared memory mapped with the UDP-only profile: "
                + "; ".join(
                    f"{h}: {cmd[:60]}: {sorted(f)[:3]}" for h, procs in self.shm.items() for cmd, f in procs.values()
                )
            )
        frame_bytes = self.hand_frames * HAND_FRAME_BYTES
        remote = [h for h in self.hosts if h.arms and h.name != self.robot]
        robot_tx = self.link_bytes.get(self.robot, (0, 0))[1]
        if remote and robot_tx < 0.9 * frame_bytes * sum(len(h.arms) for h in remote):
            out.append(f"the robot's eth0 sent {robot_tx} bytes, less than the hand frames of the remote chains")
        for h in remote:
            rx = self.link_bytes.get(h.name, (0, 0))[0]
            if rx < 0.9 * frame_bytes * len(h.arms):
                out.append(
                    f"{h.name}'s eth0 received {rx} bytes, less than its arms' {self.hand_frames} hand frames each "
                    f"({frame_bytes} bytes): the frames did not cross the network"
                )
        for host, counts in self.node_env.items():
            wrong = {k: n for k, n in counts.items() if k != self.expected_env.get(host)}
            if wrong or not counts:
                out.append(
                    f"{host}: processes with (ROS_AUTOMATIC_DISCOVERY_RANGE, ROS_STATIC_PEERS) other than "
                    f"{self.expected_env.get(host)}: {wrong or 'none read'}"
                )
        for h in self.hosts:
            if "arm_guard.enabled=false" in h.launcher_sets:
                continue
            line = self.guards.get(h.name, "")
            named = [a for a in self.arms if a != SINGLE_ARM]
            missing = [a for a in named if a in h.arms and f"/{a}/arm/joint_velocity_cmd" not in line]
            foreign = [a for a in named if a not in h.arms and f"/{a}/arm/joint_velocity_cmd" in line]
            if not line or missing or foreign:
                what = f"does not stop {missing}" if missing else f"stops another host's arm {foreign}"
                out.append(f"{h.name}: its arm guard {what if line else 'never got ready'}")
        return out

    def summary(self) -> str:
        s = self.results.get("summary", {})
        status = self.results.get("simulator_status", {})
        links = ", ".join(f"{h} rx {rx / 1e6:.1f} MB tx {tx / 1e6:.1f} MB" for h, (rx, tx) in self.link_bytes.items())
        mapped = sum(len(p) for p in self.shm.values())
        drops = ", ".join(f"{h} {d['udp_rcvbuf_errors']}" for h, d in self.drops.items())
        envs = "; ".join(f"{h}: {dict(c)}" for h, c in self.node_env.items())
        return (
            f"{len(self.hosts)} hosts ({', '.join(f'{h.name} {h.address}' for h in self.hosts)}): "
            f"{s.get('effective', 0)}/{s.get('leaves', 0)} leaves effective, by arm {self.sprayed}; "
            f"{self.hand_frames} hand frames per arm ({self.hand_frames * HAND_FRAME_BYTES / 1e6:.1f} MB), "
            f"{status.get('lockstep_timeouts')} lockstep timeouts; eth0 {links}; "
            f"UDP datagrams dropped for a full receive buffer {drops}; "
            f"Fast DDS shared memory mapped by {mapped} of {self.pids_checked} processes "
            f"({len(self.shared_across_hosts)} files on more than one host); nodes' (discovery range, static peers) "
            f"{envs}; {self.wall_s:.1f} s wall"
        )


def _guard_ready_line(run_dir: Path | None) -> str:
    from spray_arm_driver.arm_guard import READY

    log = run_dir / "logs" / "arm_guard.log" if run_dir else None
    if not log or not log.is_file():
        return ""
    return next((ln for ln in log.read_text(errors="replace").splitlines() if ln.startswith(READY)), "")


def run_spray(
    domain: int,
    work_dir: Path,
    layout: str = "arms",
    hosts: Sequence[Host] | None = None,
    common_sets: Sequence[str] | None = None,
    row: Row | None = None,
    timeout: float = 180.0,
    extra_sets: Sequence[str] = (),
    log=None,
    profile: Path | None = None,
    discovery: str = "SUBNET",
    static_peers: bool = True,
    multicast: bool = True,
) -> SprayAcrossHosts:
    """A short lockstep spray (`row`, default the layout's: `ROWS`) of the graph split over the hosts of `layout`
    (`layout_hosts`; or `hosts` with `common_sets`), each a namespace on a private subnet, with `profile` (default
    the UDP-only one), `discovery` and the other hosts as static peers (unless `static_peers` is false:
    discovery by multicast alone); returns the evaluator's results, the bytes each host's eth0 carried, the Fast
    DDS shared-memory files the graph's processes mapped and the discovery environment of every node (sampled
    every 0.5 s). The robot host is the one running the simulator (its launcher ends the run). Raises
    NamespacesNotAllowed when namespaces cannot be made."""
    say = log or (lambda text: None)
    work_dir.mkdir(parents=True, exist_ok=True)
    if hosts is None:
        hosts, layout_sets = layout_hosts(layout)
    else:
        hosts, layout_sets = list(hosts), []
    common_sets = list(layout_sets if common_sets is None else common_sets)
    row = row or ROWS.get(layout, SHORT_ROW)
    robot = next(h for h in hosts if "simulator.enabled=false" not in h.launcher_sets)
    scenario = short_scenario(work_dir / "scenario.yaml", row)
    common = ["mode=lockstep", "record=false", *common_sets, *extra_sets]
    robot_sets = [
        f"simulator.parameters.scenario_file={scenario}",
        f"simulator.parameters.seed={row.seed}",
        "simulator.parameters.startup_timeout=30.0",  # discovery across hosts: allow more than the default 10 s
        "simulator.parameters.lockstep_timeout=0.5",
    ]
    expected = {
        h.name: (discovery, ";".join(peers_of(h, hosts)) if static_peers and peers_of(h, hosts) else None)
        for h in hosts
    }
    t0 = time.monotonic()
    shm: dict[str, dict[int, tuple[str, set]]] = {h.name: {} for h in hosts}
    checked: set[int] = set()
    envs: dict[str, dict[int, tuple]] = {h.name: {} for h in hosts}  # host -> pid -> (range, peers)
    names: dict[int, str] = {}
    with HostNetwork(hosts, multicast=multicast) as net:
        say("network: " + ", ".join(f"{net.namespace(h)} {h.address}" for h in hosts))
        before = {h.name: net.link_bytes(h) for h in hosts}
        drops0 = {h.name: net.net_counters(h) for h in hosts}
        graph = MultiHostGraph(
            hosts,
            net,
            domain,
            work_dir,
            common,
            {robot.name: robot_sets},
            env_of=lambda h: launcher_env(domain, profile),
            network_of=lambda h: network_sets(h, hosts, discovery, static_peers),
        )
        try:
            robot_launcher = graph.launchers[robot.name]
            launcher_cmd = {name: process_name(L.proc.pid) for name, L in graph.launchers.items()}
            deadline = time.monotonic() + timeout
            while robot_launcher.proc.poll() is None and time.monotonic() < deadline:
                for host, pids in graph.pids_by_host().items():
                    checked |= pids
                    for pid, files in shm_mappings(pids).items():
                        shm[host].setdefault(pid, (process_name(pid), set()))[1].update(files)
                    for pid in pids - set(envs[host]) - {graph.launchers[host].proc.pid}:
                        # a child not yet exec'd still has the launcher's command line and environment: asked again;
                        # the launcher's own `fastdds shm clean` (a tool, not a node) has the launcher's environment
                        name = process_name(pid)
                        if name in ("?", launcher_cmd[host]) or "shm clean" in name:
                            continue
                        value = environ_value(pid, "ROS_AUTOMATIC_DISCOVERY_RANGE")
                        if value is not None:
                            envs[host][pid] = (value, environ_value(pid, "ROS_STATIC_PEERS"))
                            names[pid] = name
                time.sleep(0.5)
            robot_exit = robot_launcher.proc.poll()
            if robot_exit is None:
                say(f"the robot's launcher did not end within {timeout:g} s:\n{graph.tail()}")
            after = {h.name: net.link_bytes(h) for h in hosts}
            drops = {
                h.name: {k: v - drops0[h.name][k] for k, v in net.net_counters(h).items()} for h in hosts
            }  # fmt: skip
        finally:
            graph.stop()
    wall = time.monotonic() - t0
    run_dirs = {h.name: graph.run_dir(h.name) for h in hosts}
    found = run_dirs[robot.name] / "results.json" if run_dirs[robot.name] else None
    results = json.loads(found.read_text()) if found and found.is_file() else {}
    status = results.get("simulator_status", {})
    return SprayAcrossHosts(
        hosts=hosts,
        robot=robot.name,
        results=results,
        results_path=found if results else None,
        wall_s=wall,
        robot_exit=robot_exit,
        link_bytes={h: (after[h][0] - before[h][0], after[h][1] - before[h][1]) for h in after},
        drops=drops,
        shm={h: procs for h, procs in shm.items() if procs},
        pids_checked=len(checked),
        hand_frames=int(status.get("hand_frames") or 0),
        udp_only=profile is None or Path(profile).name == UDP_PROFILE_NAME,
        node_env={h: {k: sum(1 for v in e.values() if v == k) for k in set(e.values())} for h, e in envs.items()},
        expected_env=expected,
        guards={h: _guard_ready_line(d) for h, d in run_dirs.items()},
        notes=([] if results else [graph.tail()])
        + [f"{h} pid {pid} {names[pid]}: {v}" for h, e in envs.items() for pid, v in e.items() if v != expected[h]],
    )


# --------------------------------------------------------------------------------------------- the latency probe
def probe_main(argv: Sequence[str]) -> int:
    """`python -m spray_eval.multi_host probe`: run on a host (under `ip netns exec`), subscribe to the chain's
    small stage topics of each arm of --namespaces (raw, keyed by the header stamp, the hand image's), note the
    first DDS reception of each stamp per arm and stage, and write {arm: {stage: {stamp ns: reception ns}}} as
    JSON (arm "" the root namespace's) when stopped (SIGINT/SIGTERM) or after --seconds. Prints "ready" once
    subscribed and "first <arm>/<stage>" at the first message of each."""
    ap = argparse.ArgumentParser(prog="multi_host probe")
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--stages", default="features,twist,command")
    ap.add_argument("--namespaces", default="", help="the arms' namespaces, comma separated ('': the root one)")
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)

    import rclpy
    from geometry_msgs.msg import TwistStamped
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from spray_core.ros import topics
    from spray_interfaces.msg import MomentFeatures
    from spray_sim.lockstep import cdr_header_stamp_ns

    stage_topics = {
        "features": (topics.FEATURES, MomentFeatures),
        "twist": (topics.TWIST_CMD, TwistStamped),
        "command": (topics.JOINT_VELOCITY_CMD, JointState),
    }
    stages = [s for s in args.stages.split(",") if s]
    arms = [ns.strip().strip("/") for ns in args.namespaces.split(",")]
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    context = Context()
    rclpy.init(context=context, domain_id=args.domain)
    node = rclpy.create_node(f"multi_host_probe_{os.getpid()}", context=context)
    seen: dict[str, dict[str, dict[int, int]]] = {a: {s: {} for s in stages} for a in arms}

    def sink(arm, stage):
        def on_message(data, info):
            recv = info.get("received_timestamp") or time.time_ns()
            stamp = cdr_header_stamp_ns(bytes(data))
            if not seen[arm][stage]:
                print(f"first {arm}/{stage}", flush=True)
            seen[arm][stage].setdefault(stamp, recv)

        return on_message

    for arm in arms:
        for s in stages:
            topic, cls = stage_topics[s]
            node.create_subscription(
                cls, topics.arm_topic(f"/{arm}" if arm else "", topic), sink(arm, s), qos, raw=True
            )
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(node)
    print("ready", flush=True)
    end = time.monotonic() + args.seconds
    try:
        while not stop.is_set() and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
    finally:
        Path(args.out).write_text(
            json.dumps({a: {s: {str(k): v for k, v in d.items()} for s, d in st.items()} for a, st in seen.items()})
        )
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
    return 0


class Probe:
    """A probe process (probe_main) on a host; `result()` stops it and returns {arm: {stage: {stamp: reception
    ns}}}."""

    def __init__(
        self,
        net: HostNetwork,
        host: Host | str,
        env: dict,
        domain: int,
        stages: str,
        out: Path,
        namespaces: Sequence[str] = ("",),
    ):
        self.out = out
        argv = [*net.prefix(host), sys.executable, "-m", "spray_eval.multi_host", "probe", "--domain", str(domain)]
        argv += ["--stages", stages, "--namespaces", ",".join(namespaces), "--out", str(out)]
        self.proc = subprocess.Popen(
            argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
        )
        self.lines: list[str] = []
        self.reader = threading.Thread(target=lambda: self.lines.extend(self.proc.stdout), daemon=True)
        self.reader.start()

    def saw(self, text: str) -> bool:
        return any(text in ln for ln in list(self.lines))

    def result(self, timeout: float = 10.0) -> dict[str, dict[str, dict[int, int]]]:
        from spray_core.ros.process import stop_process

        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                stop_process(self.proc, timeout=5.0)
        self.reader.join(timeout=2.0)
        if not self.out.is_file():
            raise RuntimeError("the probe wrote no result:\n" + "".join(self.lines[-20:]))
        data = json.loads(self.out.read_text())
        return {a: {s: {int(k): int(v) for k, v in d.items()} for s, d in st.items()} for a, st in data.items()}


# --------------------------------------------------------------------------------------------- command line
def sets_main(argv: Sequence[str]) -> int:
    """`python -m spray_eval.multi_host sets <host> [--layout arms|single] [--peers a,b] [--discovery SUBNET]`:
    the launcher's --set options of that computer of the layout, one per line (the layout's robot file, the nodes
    of the other computers disabled or left to local_arms, the discovery range and the other computers' addresses
    as static peers), for `scripts/launch.py $(...)` on a real computer."""
    ap = argparse.ArgumentParser(prog="multi_host sets")
    ap.add_argument("host", help="arms: robot, arm_front, arm_rear; single: robot, control")
    ap.add_argument("--layout", choices=("arms", "single"), default="arms")
    ap.add_argument("--peers", default="", help="the other computers' addresses, comma separated")
    ap.add_argument("--discovery", default="SUBNET")
    args = ap.parse_args(argv)
    hosts, common = layout_hosts(args.layout)
    host = next((h for h in hosts if h.name == args.host), None)
    if host is None:
        ap.error(f"host {args.host!r}: the {args.layout} layout has {', '.join(h.name for h in hosts)}")
    peers = [p.strip() for p in args.peers.split(",") if p.strip()]
    for item in [
        *common,
        *host.launcher_sets,
        f"discovery_range={args.discovery}",
        f"static_peers=[{','.join(peers)}]",
    ]:
        print(f"--set {item}")
    return 0


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["probe"]:
        return probe_main(argv[1:])
    if argv[:1] == ["sets"]:
        return sets_main(argv[1:])
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--layout", choices=("arms", "single"), default="arms")
    ap.add_argument("--domain", type=int, default=92)
    ap.add_argument("--out", default="", help="work directory (default: a temporary one)")
    ap.add_argument("--no-multicast", action="store_true", help="the switch forwards no multicast")
    args = ap.parse_args(argv)
    work = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="multi_host_"))
    try:
        run = run_spray(
            args.domain, work, args.layout, multicast=not args.no_multicast, log=lambda t: print(t, flush=True)
        )
    except NamespacesNotAllowed as exc:
        print(f"network namespaces not allowed here: {exc}", file=sys.stderr)
        return 2
    print(run.summary())
    from spray_eval.spray_run import leaf_line

    for lf in run.results.get("leaves", []):
        print("  " + leaf_line(lf))
    problems = run.problems()
    print("ok" if not problems else "PROBLEMS: " + "; ".join(problems))
    print(f"work directory: {work}")
    return 0 if not problems else 1


if __name__ == "__main__":
    sys.exit(main())
