"""The Foxglove bridge in `airdamper up --sim --view`, seen by a client speaking the Foxglove WebSocket
protocol (airdamper_rig.view.foxglove_client) and by an rclpy probe on the same random domain.

The client decodes /lvdt/base and /transmissibility/curve from the forwarded CDR (byte-identical to what a ROS
subscriber gets), calls a node's service through the bridge, and gets, sets and is refused parameters; the
ROS subscription behind a channel exists only while a client subscribes. One graph for the module.
"""

from __future__ import annotations

import subprocess
from collections.abc import Iterator

import numpy as np
import pytest
from conftest import VENV_BIN, RosProbe, random_domain_id, release_domain_id, wait_until
from test_bringup_graph import kill_leftovers, start_up, stop_up, wait_graph_up

from airdamper_rig.contract import CURVE_COLUMNS, TOPICS
from airdamper_rig.view import free_local_port
from airdamper_rig.view.foxglove_client import FoxgloveClient, ServiceCallError
from airdamper_rig.view.schemas import message_schema

pytestmark = [pytest.mark.integration, pytest.mark.graph, pytest.mark.slow]
ZETA = "/pressure_controller.target_zeta_a"


@pytest.fixture(scope="module")
def bridge(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[FoxgloveClient, RosProbe, int]]:
    tmp = tmp_path_factory.mktemp("view_bridge")
    port = free_local_port()
    params = tmp / "bridge.yaml"
    params.write_text(f"foxglove_bridge:\n  ros__parameters:\n    port: {port}\n")
    with pytest.MonkeyPatch.context() as mp:
        domain = random_domain_id()
        mp.setenv("ROS_DOMAIN_ID", str(domain))
        mp.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        mp.setenv("PYTHONUNBUFFERED", "1")
        up = start_up(tmp, "--view", "--params", str(params))
        probe = RosProbe()
        client = None
        try:
            wait_graph_up(up)
            client = FoxgloveClient(f"ws://127.0.0.1:{port}", timeout_s=60.0)
            yield client, probe, port
        finally:
            if client is not None:
                client.close()
            probe.close()
            stop_up(up)
            kill_leftovers(up)
            release_domain_id(domain)


def test_every_graph_topic_is_advertised_with_its_ros2msg_schema(bridge) -> None:
    client, _, _ = bridge
    info = client.state.server_info
    assert {"parameters", "services", "time"} <= set(info["capabilities"])
    expected = {t.name: t.type for t in TOPICS}  # every topic of the graph's contract
    for topic, msgtype in expected.items():
        channel = client.channel(topic, timeout_s=30)
        assert (channel["encoding"], channel["schemaEncoding"]) == ("cdr", "ros2msg"), topic
        assert channel["schemaName"] == msgtype and channel["schema"] == message_schema(msgtype), topic


def test_lvdt_base_arrives_as_the_same_cdr_bytes_timed_by_its_stamp(bridge) -> None:
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    client, probe, _ = bridge
    direct: list[bytes] = []
    reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    probe.node.create_subscription(JointState, "/lvdt/base", direct.append, reliable, raw=True)
    sub = client.subscribe("/lvdt/base")
    messages = client.messages(sub, 200, timeout_s=60)
    decoded = [deserialize_message(m.payload, JointState) for m in messages]
    assert all(list(js.name) == ["base"] and len(js.position) == 1 for js in decoded)
    assert np.all(np.isfinite([js.position[0] for js in decoded]))
    stamps = [js.header.stamp.sec * 1_000_000_000 + js.header.stamp.nanosec for js in decoded]
    assert [m.log_time_ns for m in messages] == stamps, "log time = header.stamp"
    assert np.all(np.diff(stamps) > 0)
    # byte for byte what a ROS subscriber receives (match on the stamp)
    assert wait_until(lambda: len(direct) > 100, 30)
    direct_by_stamp = {}
    for d in list(direct):
        h = deserialize_message(d, JointState).header.stamp
        direct_by_stamp[h.sec * 1_000_000_000 + h.nanosec] = d
    later = client.messages(sub, len(messages) + 50, timeout_s=30)
    common = [m for m in later if m.log_time_ns in direct_by_stamp]
    assert len(common) > 20
    assert all(m.payload == direct_by_stamp[m.log_time_ns] for m in common)
    # the Time capability follows the sim clock the stamps are on
    assert client.wait_for(lambda s: s.time_ns, "server time")
    assert abs(client.state.time_ns - later[-1].log_time_ns) < 5_000_000_000


def test_an_unstamped_topic_is_timed_by_its_receipt_on_the_sim_clock_not_by_its_batch(bridge) -> None:
    client, _, _ = bridge
    sub = client.subscribe("/damper/valve_command")  # std_msgs/Float64 at 100 Hz, forwarded in batches
    messages = client.messages(sub, 60, timeout_s=30)[-50:]
    log_times = np.array([m.log_time_ns for m in messages])
    assert np.all(np.diff(log_times) > 0), "each message its own time, not its batch's"
    assert 5e6 < np.mean(np.diff(log_times)) < 20e6, "the 10 ms publishing period, on average"
    assert client.wait_for(lambda s: s.time_ns, "server time")
    assert abs(client.state.time_ns - log_times[-1]) < 5_000_000_000, "on the sim clock"
    client.unsubscribe(sub)


def test_curve_decodes_and_a_service_call_goes_through(bridge) -> None:
    from rclpy.serialization import deserialize_message, serialize_message
    from std_msgs.msg import Float64MultiArray
    from std_srvs.srv import Trigger

    from airdamper_rig.nodes.transmissibility_msgs import msg_to_rows

    client, _, _ = bridge
    sub = client.subscribe("/transmissibility/curve")
    first = client.messages(sub, 1, timeout_s=30)  # latched: delivered on subscription
    curve = deserialize_message(first[0].payload, Float64MultiArray)
    assert [d.label for d in curve.layout.dim] == ["points", ",".join(CURVE_COLUMNS)]
    assert msg_to_rows(curve) == [] or set(msg_to_rows(curve)[0]) == set(CURVE_COLUMNS)
    name = "/transmissibility_estimator/clear_curve"
    service = client.wait_for(lambda s: s.services.get(name), name)
    assert service["type"] == "std_srvs/srv/Trigger"
    assert (
        service["response"]["schemaEncoding"] == "ros2msg" and "bool success" in service["response"]["schema"]
    )
    answer = deserialize_message(
        client.call_service(name, serialize_message(Trigger.Request())), Trigger.Response
    )
    assert answer.success and "cleared" in answer.message
    after = client.messages(sub, len(first) + 1, timeout_s=30)  # clearing republishes the curve
    assert msg_to_rows(deserialize_message(after[-1].payload, Float64MultiArray)) == []
    with pytest.raises(ServiceCallError, match="deserialize"):
        client.call_service(name, b"\x00\x01")  # not a Trigger request


def test_parameters_read_set_and_refused_through_the_bridge(bridge) -> None:
    client, probe, port = bridge
    assert probe.dump_parameters("/foxglove_bridge")["port"] == port  # its own parameter services work
    every = client.get_parameters([], timeout_s=60)
    assert ZETA in every and "/cam_motor.excitation_hz" in every
    assert every["/pressure_controller.sprung_mass_kg"] == pytest.approx(4.0)
    assert client.set_parameters({ZETA: 0.3}, timeout_s=30) == {ZETA: 0.3}
    assert probe.dump_parameters("/pressure_controller")["target_zeta_a"] == pytest.approx(0.3)
    assert client.set_parameters({"/cam_motor.excitation_hz": 0}, timeout_s=30) == {
        "/cam_motor.excitation_hz": 0.0
    }
    refused = client.set_parameters({ZETA: 0.1}, timeout_s=30)
    assert refused == {ZETA: 0.3}, "a refused set leaves the old value"
    status = client.wait_for(
        lambda s: next((m for m in s.statuses if m.get("id") == ZETA), None), "refusal status", 10
    )
    assert status["level"] == 2 and "refused" in status["message"] and "reachable zeta_a" in status["message"]
    assert probe.dump_parameters("/pressure_controller")["target_zeta_a"] == pytest.approx(0.3)
    read_only = client.set_parameters({"/pressure_controller.sprung_mass_kg": 5.0}, timeout_s=30)
    assert read_only["/pressure_controller.sprung_mass_kg"] == pytest.approx(4.0)


def test_parameter_changes_are_pushed_to_subscribed_clients(bridge) -> None:
    client, probe, _ = bridge
    client.subscribe_parameter_updates([ZETA])
    seen = len(client.state.parameter_values)
    assert probe.set_parameters("/pressure_controller", {"target_zeta_a": 0.31}) == [""]
    pushed = client.wait_for(
        lambda s: [
            m for m in s.parameter_values[seen:] if "id" not in m and m["parameters"][0]["name"] == ZETA
        ],
        "pushed parameter value",
        30,
    )
    assert pushed[-1]["parameters"][0]["value"] == pytest.approx(0.31)
    assert client.set_parameters({ZETA: 0.33}, timeout_s=30) == {ZETA: 0.33}


def test_ros_subscription_exists_only_while_a_client_subscribes(bridge) -> None:
    client, probe, _ = bridge

    def bridge_subscribed() -> bool:
        infos = probe.node.get_subscriptions_info_by_topic("/damper/valve_command")
        return any(i.node_name == "foxglove_bridge" for i in infos)

    assert not bridge_subscribed()
    sub = client.subscribe("/damper/valve_command")
    assert wait_until(bridge_subscribed, 30)
    assert client.messages(sub, 5, timeout_s=30)
    client.unsubscribe(sub)
    assert wait_until(lambda: not bridge_subscribed(), 30)


def test_a_second_bridge_on_a_taken_port_fails_in_one_line(bridge) -> None:
    _, _, port = bridge
    proc = subprocess.run(
        [
            str(VENV_BIN / "foxglove_bridge"),
            "--ros-args",
            "-p",
            f"port:={port}",
            "-r",
            "__node:=second_bridge",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert f"cannot start the WebSocket server on 127.0.0.1:{port}" in proc.stderr
    assert "Traceback" not in proc.stderr
