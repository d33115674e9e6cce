"""The shipped graph across computers (spray_eval.multi_host): a robot host (the simulator, the state publisher, the
evaluator) and a control host (the arm guard, the control chain, the scene localizer), each a Linux network
namespace on a private subnet the test creates (a bridge in a switch namespace, veth pairs to it; nothing in the
machine's own namespace), DDS over UDP only (the UDP-only profile, ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET, the
other host as ROS_STATIC_PEERS). A short lockstep spray (3 leaves, the first at 0.7 m, 0.15 m/s) across them:
every arm sprayed at least one leaf effectively (the evaluator's results.json), no process mapped Fast DDS shared
memory (/proc/<pid>/maps and fds: no /dev/shm/fastrtps_*), the hand frames crossed the robot's eth0 (its byte
counter), and the namespaces are gone afterwards. Skipped, saying why, where the machine does not allow network
namespaces (no root, no CAP_SYS_ADMIN, no iproute2).

Run: scripts/run.sh python -m pytest tests/integration/test_multi_host.py -q   (~15 s per test)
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


def test_every_arm_sprays_with_its_chain_on_another_host(namespaces_allowed, ros_domains, tmp_path):
    result = run(ros_domains, tmp_path)
    assert not result.problems(), result.summary() + "\n" + "\n".join(result.problems() + result.notes)
    assert result.robot_exit == 0, result.summary()
    # the robot's eth0 carried the hand frames to the control host, and nothing used shared memory
    rx_control = result.link_bytes["control"][0]
    assert rx_control >= 0.9 * result.hand_frames * multi_host.HAND_FRAME_BYTES, result.summary()
    assert not result.shm, result.summary()


def test_static_peers_alone_connect_the_hosts_on_a_network_without_multicast(namespaces_allowed, ros_domains, tmp_path):
    """The switch forwards no multicast (as many Wi-Fi access points): discovery between the hosts rests on
    ROS_STATIC_PEERS alone (within a host multicast still loops back)."""
    result = run(ros_domains, tmp_path, multicast=False)
    assert not result.problems(), result.summary() + "\n" + "\n".join(result.problems() + result.notes)


def test_the_hosts_are_split_as_on_the_robot():
    """The robot computer runs the simulator (arm and cameras), the state publisher and the evaluator; the control
    computer the arm guard, the chain and the scene localizer; each node of the graph on one host at most."""
    nodes = multi_host.graph_node_names()
    robot, control = multi_host.default_hosts("10.213.9", nodes)
    assert (robot.name, robot.address, control.name, control.address) == (
        "robot",
        "10.213.9.1",
        "control",
        "10.213.9.2",
    )

    def runs(host):
        return {n for n in nodes if f"{n}.enabled=false" not in host.launcher_sets}

    assert runs(robot) == {"simulator", "state_publisher", "evaluator"}
    assert {"arm_guard", "velocity_driver", "planner", "moment_extractor", "scene_localizer"} <= runs(control)
    assert not runs(robot) & runs(control)
    env = multi_host.host_env(control, [robot, control], 42)
    assert (env["ROS_DOMAIN_ID"], env["ROS_AUTOMATIC_DISCOVERY_RANGE"], env["ROS_STATIC_PEERS"]) == (
        "42",
        "SUBNET",
        "10.213.9.1",
    )
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"].endswith("fastdds_udp_profile.xml")
