"""The shipped graph across computers (spray_eval.multi_host), each a Linux network namespace on a private subnet
the test creates (a bridge in a switch namespace, veth pairs to it; nothing in the machine's own namespace), DDS
over UDP only (the UDP-only profile; the launcher settings discovery_range=SUBNET and static_peers=[the other
hosts]).

- A host per arm (the issue's layout): `robot` (simulator, state publisher, scene localizer, crop scheduler,
  evaluator), `arm_front` and `arm_rear` (each its arm's chain, local_arms=[<arm>], and an arm guard that stops
  that arm). The two-arm spray test's row (6 leaves, constant 0.45 m/s, seed 1: the front arm alone cannot keep
  up): every arm sprayed at least one leaf effectively (results.json leaves[*].arm), each arm's nozzle never open
  without a target, no joint on its hard stop, no stale command; no process mapped Fast DDS shared memory
  (/proc/<pid>/maps and fds), each arm's hand frames crossed its host's eth0 (the byte counters), every node had
  the discovery range and peers of its launcher's settings (/proc/<pid>/environ).
- The single-arm split (robot / control) on a network whose switch forwards no multicast: static peers alone.
- The layout itself, offline: which node runs where (the launcher's own graph building).
The namespaces are gone afterwards. Skipped, saying why, where the machine does not allow network namespaces (no
root, no CAP_SYS_ADMIN, no iproute2).

Run: scripts/run.sh python -m pytest tests/integration/test_multi_host.py -q   (~35 s here: 16 s + 12 s of runs)
"""

import os

import pytest

from spray_eval import multi_host


@pytest.fixture
def namespaces_allowed():
    try:
        multi_host.check_namespaces_allowed()
    except multi_host.NamespacesNotAllowed as exc:
        pytest.skip(f"network namespaces not allowed here: {exc}")


def ours() -> list[str]:
    """This process's namespaces (spray<pid>_<host>)."""
    return [n for n in multi_host.list_namespaces() if n.startswith(f"{multi_host.PREFIX}{os.getpid()}_")]


def run(ros_domains, tmp_path, **kwargs) -> multi_host.SprayAcrossHosts:
    try:
        result = multi_host.run_spray(ros_domains(1)[0], tmp_path, log=print, **kwargs)
    except multi_host.NamespacesNotAllowed as exc:
        pytest.skip(f"network namespaces not allowed here: {exc}")
    print(result.summary())
    assert not ours(), f"namespaces left behind: {ours()}"
    return result


def test_each_arm_sprays_with_its_chain_on_a_host_of_its_own(namespaces_allowed, ros_domains, tmp_path):
    result = run(ros_domains, tmp_path, layout="arms")
    text = result.summary() + "\n" + "\n".join(result.problems() + result.notes)
    assert not result.problems(), text
    assert result.robot_exit == 0, text
    results = result.results
    assert results["complete"] and set(results["arms"]) == set(multi_host.TWO_ARMS), text
    by_arm = result.sprayed
    assert all(by_arm[a] >= 1 for a in multi_host.TWO_ARMS), (by_arm, text)
    for arm, doc in results["arms"].items():  # the safety figures (problems() checks them too), said here
        assert doc["nozzle_open_without_target"] == 0, (arm, text)
    status = results["simulator_status"]
    assert status["arms"] == 2 and status["joint_limit_hits"] == 0, text
    assert (status["stale_commands"], status["stale_commands_refused"]) == (0, 0), text
    # each arm host received its arm's hand frames over its eth0; nothing used shared memory
    for arm in multi_host.TWO_ARMS:
        assert result.link_bytes[arm][0] >= 0.9 * result.hand_frames * multi_host.HAND_FRAME_BYTES, text
    assert not result.shm, text
    # one arm guard per arm host, each stopping its own arm (the other's is the other host's guard's)
    for arm, other in zip(multi_host.TWO_ARMS, multi_host.TWO_ARMS[::-1], strict=True):
        assert f"/{arm}/" in result.guards[arm] and f"/{other}/" not in result.guards[arm], result.guards


def test_static_peers_alone_connect_the_hosts_on_a_network_without_multicast(namespaces_allowed, ros_domains, tmp_path):
    """The single-arm split (robot / control); the switch forwards no multicast (as many Wi-Fi access points):
    discovery between the hosts rests on the launcher's static_peers alone (within a host multicast still loops
    back)."""
    result = run(ros_domains, tmp_path, layout="single", multicast=False)
    assert not result.problems(), result.summary() + "\n" + "\n".join(result.problems() + result.notes)
    assert result.sprayed == {"arm": 3}, result.summary()


def test_the_hosts_are_split_as_on_the_robot():
    """Built as each host's launcher builds its graph: the robot host runs the simulator, the state publisher, the
    scene localizer, the crop scheduler, the evaluator, the recorder and the live view, and no arm's chain; each
    arm host its arm's chain (in the arm's namespace and container) and an arm guard for that arm; every node of
    the one-computer graph runs on exactly one host (the guard aside); the discovery settings name the other
    hosts."""
    from spray_launch.cli import DEFAULT_GRAPH, find_graph
    from spray_launch.graph import build_graph, load_graph_file

    path = find_graph(DEFAULT_GRAPH)
    raw = load_graph_file(path)
    hosts, common = multi_host.layout_hosts("arms", "10.213.9")
    assert [(h.name, h.address, h.arms) for h in hosts] == [
        ("robot", "10.213.9.1", ()),
        ("arm_front", "10.213.9.2", ("arm_front",)),
        ("arm_rear", "10.213.9.3", ("arm_rear",)),
    ]
    runs, guards = {}, {}
    for h in hosts:
        sets = [*common, "record=true", "live_view=true", *h.launcher_sets, *multi_host.network_sets(h, hosts)]
        graph = build_graph(raw, source=path, overrides=sets)
        assert graph.settings["discovery_range"] == "SUBNET"
        assert graph.settings["static_peers"] == [o.address for o in hosts if o is not h]
        runs[h.name] = {n.name: (n.namespace, n.container) for n in graph.nodes}
        guards[h.name] = next((n.args for n in graph.nodes if n.name == "arm_guard"), None)
    robot_nodes = {"simulator", "state_publisher", "scene_localizer", "crop_scheduler", "evaluator", "recorder"}
    assert set(runs["robot"]) == {*robot_nodes, "live_view"}  # the bag and the viewer where the cameras are
    for arm in multi_host.TWO_ARMS:
        chain = {
            f"{arm}_{n}": (f"/{arm}", f"{arm}_control") for n in ("velocity_driver", "planner", "moment_extractor")
        }
        assert runs[arm] == {"arm_guard": ("", None), **chain}
        assert guards[arm][guards[arm].index("--arm-namespaces") + 1] == f"/{arm}"  # its own arm's chain
    one = build_graph(raw, source=path, overrides=[*common, "record=true", "live_view=true"])
    everywhere = [n for names in runs.values() for n in names if n != "arm_guard"]
    assert sorted(everywhere) == sorted(n.name for n in one.nodes if n.name != "arm_guard")

    robot, control = multi_host.default_hosts("10.213.9")  # the single arm: robot / control

    def single(host):
        return {n for n in multi_host.graph_node_names() if f"{n}.enabled=false" not in host.launcher_sets}

    assert single(robot) == {"simulator", "state_publisher", "evaluator", "recorder", "live_view"}
    assert {"arm_guard", "velocity_driver", "planner", "moment_extractor", "scene_localizer"} <= single(control)
    assert not single(robot) & single(control)
    env = multi_host.host_env(control, [robot, control], 42)
    assert (env["ROS_DOMAIN_ID"], env["ROS_AUTOMATIC_DISCOVERY_RANGE"], env["ROS_STATIC_PEERS"]) == (
        "42",
        "SUBNET",
        "10.213.9.1",
    )
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"].endswith("fastdds_udp_profile.xml")
    launcher = multi_host.launcher_env(42)  # as scripts/env.sh gives: the settings set the nodes' discovery
    assert launcher["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and "ROS_STATIC_PEERS" not in launcher
