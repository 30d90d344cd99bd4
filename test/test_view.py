"""The live view's pure layers: ros2msg schemas from the installed files, parameter names and values, the
Foxglove layout file, the page's state, and the page server (HTTP + WebSocket) without ROS."""

from __future__ import annotations

import asyncio
import json
import math
import struct
import subprocess
import sys
import threading
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from websockets.sync.client import connect

from airdamper_rig.estimation.curve import CURVE_COLUMNS
from airdamper_rig.model.frf import frf_maxwell, frf_three_element
from airdamper_rig.model.geometry import RigGeometry
from airdamper_rig.view import params, schemas
from airdamper_rig.view.layout import CURVE_SCRIPT_OUTPUT, LAYOUT_TOPICS, layout_json
from airdamper_rig.view.server import STATIC, LiveServer, SetResult, static_file
from airdamper_rig.view.state import ViewState, curve_points

REPO = Path(__file__).resolve().parents[1]
# every message type the graph publishes (README topic table), plus what rclpy nodes add
GRAPH_TYPES = (
    "sensor_msgs/msg/JointState",
    "sensor_msgs/msg/FluidPressure",
    "std_msgs/msg/Float64",
    "std_msgs/msg/Float64MultiArray",
    "diagnostic_msgs/msg/DiagnosticArray",
    "rosgraph_msgs/msg/Clock",
    "rcl_interfaces/msg/ParameterEvent",
    "rcl_interfaces/msg/Log",
    "lifecycle_msgs/msg/TransitionEvent",
)


# -- schemas -------------------------------------------------------------------------------------------------
def _sections(schema: str) -> dict[str, str]:
    """ros2msg text -> {type name ('' for the top type): its text}."""
    parts = schema.split(schemas.SEPARATOR + "\n")
    out = {"": parts[0]}
    for part in parts[1:]:
        header, _, text = part.partition("\n")
        assert header.startswith("MSG: "), header
        assert header[5:] not in out, f"{header} twice"
        out[header[5:]] = text
    return out


def _field_names(text: str) -> list[str]:
    """Field names of a .msg text (constants and comments left out)."""
    from rosbags.typesys import get_types_from_msg

    types = get_types_from_msg(text, "x/msg/X")
    return [name for name, _ in types["x/msg/X"][1]]


@pytest.mark.parametrize("msgtype", GRAPH_TYPES)
def test_message_schema_describes_the_installed_type(msgtype: str) -> None:
    """Every section parses, names each dependency once, and has the installed class's fields in order."""
    import importlib

    sections = _sections(schemas.message_schema(msgtype))
    for name, text in sections.items():
        full = msgtype if not name else name.replace("/", "/msg/", 1)
        package, _, cls_name = full.split("/")
        cls = getattr(importlib.import_module(f"{package}.msg"), cls_name)
        assert _field_names(text) == list(cls.get_fields_and_field_types()), full
    uses = {
        t
        for name, text in sections.items()
        for t in schemas.field_types(text, (name or msgtype).split("/")[0])
        if "/" in t
    }
    assert uses == set(sections) - {""}, "each used type is in the schema, nothing else"


def test_joint_state_schema_is_the_msg_file_then_its_dependencies() -> None:
    text = schemas.message_schema("sensor_msgs/msg/JointState")
    installed = (REPO / ".venv/share/sensor_msgs/msg/JointState.msg").read_text()
    assert text.startswith(installed.rstrip("\n") + "\n" + schemas.SEPARATOR + "\nMSG: std_msgs/Header\n")
    assert list(_sections(text)) == ["", "std_msgs/Header", "builtin_interfaces/Time"]


def test_service_schemas_split_request_and_response() -> None:
    request, response = schemas.service_schemas("rcl_interfaces/srv/SetParameters")
    assert set(_sections(request)) == {
        "",
        "rcl_interfaces/Parameter",
        "rcl_interfaces/ParameterValue",
    }
    assert _field_names(_sections(request)[""]) == ["parameters"]
    assert set(_sections(response)) == {"", "rcl_interfaces/SetParametersResult"}
    request, response = schemas.service_schemas("std_srvs/srv/Trigger")
    assert _field_names(response) == ["success", "message"]
    assert "---" not in request + response


def test_field_types_parses_every_field_form() -> None:
    text = "\n".join(
        [
            "# comment",
            "uint8 OK=0",
            "string NAME = 'a#b'",
            "int32[] a",
            "float64[3] b",
            "string<=10 c",
            "string<=5[<=4] d",
            "Point e  # same package",
            "geometry_msgs/Pose f",
            "int8 g 7  # default value",
            "",
        ]
    )
    assert schemas.field_types(text, "pkg") == [
        "int32",
        "float64",
        "string",
        "string",
        "pkg/Point",
        "geometry_msgs/Pose",
        "int8",
    ]


def test_missing_definitions_are_a_schema_error() -> None:
    with pytest.raises(schemas.SchemaError, match="no_such_pkg"):
        schemas.message_schema("no_such_pkg/msg/Nothing")
    with pytest.raises(schemas.SchemaError, match="not a service"):
        schemas.service_schemas("std_msgs/msg/Float64")
    with pytest.raises(schemas.SchemaError, match="not a ROS 2 type"):
        schemas.message_schema("Float64")


def test_leading_stamp_detection_and_extraction() -> None:
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    assert schemas.starts_with_stamp("sensor_msgs/msg/JointState")
    assert schemas.starts_with_stamp("rosgraph_msgs/msg/Clock")
    assert not schemas.starts_with_stamp("std_msgs/msg/Float64")
    assert not schemas.starts_with_stamp("std_msgs/msg/Float64MultiArray")
    js = JointState(name=["base"], position=[1e-3])
    js.header.stamp.sec, js.header.stamp.nanosec = 12, 345_678_901
    assert schemas.cdr_stamp_ns(serialize_message(js)) == 12_345_678_901
    clock = Clock()
    clock.clock.sec = 3
    assert schemas.cdr_stamp_ns(serialize_message(clock)) == 3_000_000_000
    assert schemas.cdr_stamp_ns(serialize_message(JointState())) is None  # unset stamp
    big_endian = b"\x00\x00\x00\x00" + struct.pack(">iI", 5, 7) + b"\x00" * 8
    assert schemas.cdr_stamp_ns(big_endian) == 5_000_000_007
    assert schemas.cdr_stamp_ns(b"\x00\x09\x00\x00" + b"\x01" * 12) is None  # not plain CDR
    assert schemas.cdr_stamp_ns(serialize_message(Float64(data=1.0))[:8]) is None


# -- parameters ----------------------------------------------------------------------------------------------
def test_parameter_names_and_values() -> None:
    assert (
        params.foxglove_name("pressure_controller", "target_zeta_a") == "/pressure_controller.target_zeta_a"
    )
    assert params.split_name("/n.qos_overrides./x.depth") == ("/n", "qos_overrides./x.depth")
    assert params.group_by_node(["/a.x", "/b.y", "/a.z"]) == {"/a": ["x", "z"], "/b": ["y"]}
    for bad in ["a.x", "/a", "/.x", "/a."]:
        with pytest.raises(ValueError, match=r"/node\.parameter"):
            params.split_name(bad)
    assert params.coerce(1, 0.33) == 1.0 and isinstance(params.coerce(1, 0.33), float)
    assert params.coerce(True, 0.33) is True  # the node refuses the type itself
    assert params.coerce([1, 2], [0.5]) == [1.0, 2.0]
    assert params.coerce(3, 2) == 3 and params.coerce("x", 0.1) == "x"
    zeta = params.to_foxglove("/p.z", 0.3)
    assert zeta.get_value() == 0.3 and zeta.type is not None
    assert params.to_foxglove("/p.a", [1.0, 2.0]).get_value() == [1.0, 2.0]
    assert params.to_foxglove("/p.b", [b"\x01", b"\x02"]).get_value() == b"\x01\x02"
    assert params.to_foxglove("/p.n", None).value is None
    assert params.to_foxglove("/p.s", "lab").get_value() == "lab"


# -- layout --------------------------------------------------------------------------------------------------
def test_layout_file_is_what_the_module_builds() -> None:
    assert (REPO / "config/foxglove_layout.json").read_text() == layout_json(), (
        "regenerate: python -m airdamper_rig.view.layout > config/foxglove_layout.json"
    )


def test_layout_plots_graph_topics_by_header_stamp() -> None:
    layout = json.loads(layout_json())
    paths: list[dict] = []

    def walk(node: object) -> None:
        if isinstance(node, dict):
            if node.get("panelType") == "Plot":
                paths.extend(node["config"]["paths"])
            for value in node.values():
                walk(value)
        elif isinstance(node, list):
            for value in node:
                walk(value)

    walk(layout["content"])
    topics = {p["value"].split(".")[0] for p in paths}
    assert topics <= {*LAYOUT_TOPICS, CURVE_SCRIPT_OUTPUT}
    assert {"/lvdt/base", "/lvdt/sprung", "/damper/pressure", "/damper/pressure_setpoint"} <= topics
    traces = [p for p in paths if not p["value"].startswith(CURVE_SCRIPT_OUTPUT)]
    assert all(p["timestampMethod"] == "headerStamp" for p in traces)
    script = layout["userScripts"]["curve"]["sourceCode"]
    assert '"/transmissibility/curve"' in script and f'"{CURVE_SCRIPT_OUTPUT}"' in script
    for column in ("lambda", "mt1", "mt1_ci95_low", "mt1_ci95_high", "phase_deg", "phase_std_deg"):
        assert column in CURVE_COLUMNS and f'"{column}"' in script


# -- state ---------------------------------------------------------------------------------------------------
def _row(lam: float, k: float = 0.4, zeta_a: float = 0.33, **extra: float) -> dict[str, float]:
    row = dict.fromkeys(CURVE_COLUMNS, math.nan)
    row.update(
        {
            "lambda": lam,
            "frequency_hz": 2.0 * lam,
            "mt1": 1.5,
            "mt1_std": 0.001,
            "mt1_ci95_low": 1.498,
            "mt1_ci95_high": 1.502,
            "phase_deg": -30.0,
            "phase_std_deg": 0.5,
            "k": k,
            "zeta_a": zeta_a,
            "converged": 1.0,
        }
    )
    row.update(extra)
    return row


def test_samples_reach_each_page_once_within_the_window() -> None:
    state = ViewState(window_s=1.0)
    state.add_samples("base", [0.0, 0.5], [1.0, 2.0])
    assert state.take_samples() == {"base": [[0.0, 0.5], [1.0, 2.0]]}
    assert state.take_samples() == {}
    state.add_samples("base", [1.2, 1.6], [3.0, float("nan")])  # NaN never reaches the page
    assert state.take_samples() == {"base": [[1.2], [3.0]]}
    history = state.snapshot()[1]["streams"]
    assert history["base"] == [[0.5, 1.2], [2.0, 3.0]]  # 0.0 fell out of the 1 s window
    assert history["sprung"] == [[], []]


def test_curve_points_sorted_with_95_percent_intervals() -> None:
    points = curve_points([_row(1.2), _row(0.8)])
    assert [p["lambda"] for p in points] == [0.8, 1.2]
    assert points[0]["mt1_low"] == 1.498 and points[0]["converged"] is True
    assert points[0]["phase_low"] == pytest.approx(-30.0 - 1.959964 * 0.5)
    assert curve_points([_row(1.0, mt1_ci95_low=math.nan)])[0]["mt1_low"] is None


def test_theory_at_the_measured_operating_point() -> None:
    geometry = RigGeometry()
    state = ViewState()
    state.set_live_operating_point(k=0.35, zeta_a=0.25)
    assert state.curve_message()["theory"] is None  # no geometry yet
    state.set_geometry(geometry)
    theory = state.curve_message()["theory"]
    assert (theory["k"], theory["zeta_a"], theory["source"]) == (0.35, 0.25, "damper pressure now")
    state.set_curve([_row(0.9, k=0.40, zeta_a=0.30), _row(1.1, k=0.42, zeta_a=0.32)])
    message = state.curve_message()
    theory = message["theory"]
    assert theory["source"] == "measured points"
    assert (theory["k"], theory["zeta_a"]) == pytest.approx((0.41, 0.31))
    lam = np.array(theory["lambda"])
    i = int(np.argmin(abs(lam - 1.0)))
    z1, nt = geometry.system_damping_ratio, geometry.tank_volume_ratio
    assert theory["physical"][i] == pytest.approx(
        abs(frf_three_element(lam[i], 0.41, 0.31, z1, nt)), abs=1e-5
    )
    assert theory["maxwell"][i] == pytest.approx(abs(frf_maxwell(lam[i], 0.41, 0.31, z1)), abs=1e-5)
    json.dumps(message, allow_nan=False)  # what the page gets is strict JSON
    version = state.curve_version
    state.set_live_operating_point(k=0.36)  # the points decide now: no new theory
    assert state.curve_version == version


# -- server --------------------------------------------------------------------------------------------------
def test_static_files_are_local() -> None:
    """The page loads nothing from elsewhere: no URL but its own WebSocket."""
    for entry in STATIC.iterdir():
        text = entry.read_text()
        assert "http://" not in text and "https://" not in text and "//cdn" not in text, entry.name
    assert static_file("/")[1] == "text/html; charset=utf-8"
    assert static_file("/app.js")[1].endswith("javascript; charset=utf-8")
    assert static_file("/../server.py") is None and static_file("/nothing.js") is None


@pytest.fixture
def live_server() -> Iterator[tuple[LiveServer, str]]:
    state = ViewState(window_s=5.0)
    state.set_parameter("/pressure_controller.target_zeta_a", 0.33)
    calls: list[tuple[str, object]] = []

    def setter(name: str, value: object) -> SetResult:
        calls.append((name, value))
        if isinstance(value, float) and value < 0.19:
            return SetResult(False, "needs pressure 2.2e+06 Pa abs", 0.33)
        return SetResult(True, "", value)

    server = LiveServer(state, setter, ["/pressure_controller.target_zeta_a"], host="127.0.0.1", port=0)
    server.calls = calls  # type: ignore[attr-defined]
    loop = asyncio.new_event_loop()
    stop = asyncio.Event()
    started = threading.Event()
    thread = threading.Thread(
        target=lambda: loop.run_until_complete(server.run(stop, lambda _: started.set())), daemon=True
    )
    thread.start()
    assert started.wait(10)
    yield server, f"127.0.0.1:{server.bound_port}"
    loop.call_soon_threadsafe(stop.set)
    thread.join(10)


def _recv_op(ws: object, op: str) -> dict:
    while True:
        msg = json.loads(ws.recv(timeout=5))  # type: ignore[attr-defined]
        if msg["op"] == op:
            return msg


def test_server_serves_the_page_and_streams_samples(live_server: tuple[LiveServer, str]) -> None:
    server, address = live_server
    with urllib.request.urlopen(f"http://{address}/") as response:
        assert b'<canvas id="mt1"' in response.read()
    with pytest.raises(urllib.error.HTTPError, match="404"):
        urllib.request.urlopen(f"http://{address}/missing.txt")
    server.state.add_samples("base", [1.0], [2e-3])
    with connect(f"ws://{address}/ws") as ws:
        hello = json.loads(ws.recv(timeout=5))
        assert hello == {
            "op": "hello",
            "window_s": 5.0,
            "streams": ["base", "sprung", "pressure", "setpoint"],
        }
        first = _recv_op(ws, "samples")  # the history, then only new samples
        later = _recv_op(ws, "samples") if first["streams"]["base"] == [[], []] else first
        assert later["streams"]["base"] == [[1.0], [2e-3]]
        server.state.add_samples("sprung", [1.1], [3e-3])
        assert _recv_op(ws, "samples")["streams"] == {"sprung": [[1.1], [3e-3]]}


def test_server_sets_parameters_and_reports_refusals(live_server: tuple[LiveServer, str]) -> None:
    server, address = live_server
    with connect(f"ws://{address}/ws") as ws:
        name = "/pressure_controller.target_zeta_a"
        ws.send(json.dumps({"op": "set", "id": 1, "name": name, "value": 0.30}))
        ok = _recv_op(ws, "set_result")
        assert (ok["id"], ok["ok"], ok["value"]) == (1, True, 0.30)
        assert _recv_op(ws, "params")["values"][name] == 0.30
        ws.send(json.dumps({"op": "set", "id": 2, "name": name, "value": 0.1}))
        refused = _recv_op(ws, "set_result")
        assert (refused["ok"], refused["value"]) == (False, 0.33) and "needs pressure" in refused["reason"]
        ws.send(json.dumps({"op": "set", "id": 3, "name": "/cam_motor.excitation_hz", "value": 9.0}))
        assert "cannot be set from the page" in _recv_op(ws, "set_result")["reason"]
        ws.send("not json")
        assert _recv_op(ws, "error")["reason"] == "not a JSON object"
    assert server.calls == [(name, 0.30), (name, 0.1)]  # type: ignore[attr-defined]


# -- bring-up ------------------------------------------------------------------------------------------------
def test_view_adds_the_bridge_to_the_graph_and_the_launch_file() -> None:
    import importlib.util

    from airdamper_rig.bringup.ament import resolve_executable
    from airdamper_rig.bringup.graph import graph_nodes

    for sim in (False, True):
        plain, viewed = graph_nodes(sim), graph_nodes(sim, view=True)
        assert viewed[:-1] == plain and viewed[-1].name == "foxglove_bridge"
    assert resolve_executable("foxglove_bridge").argv
    spec = importlib.util.spec_from_file_location("rig_launch", REPO / "launch" / "rig.launch.py")
    launch = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(launch)
    assert [a["name"] for a in launch.node_arguments(True, view=True)][-1] == "foxglove_bridge"
    assert "foxglove_bridge" not in [a["name"] for a in launch.node_arguments(True)]


def test_view_refuses_bad_arguments_in_one_line() -> None:
    airdamper = str(Path(sys.executable).parent / "airdamper")
    for args, word in ((["--port", "70000"], "--port"), (["--window", "nan"], "--window")):
        proc = subprocess.run([airdamper, "view", *args], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2 and word in proc.stderr and "Traceback" not in proc.stderr, proc.stderr


# ---- the Foxglove WebSocket subprotocol (issue 31) ------------------------------------------------------
def _handshake(port: int, offered: str) -> str:
    import socket

    with socket.create_connection(("127.0.0.1", port), timeout=5) as sock:
        sock.sendall(
            (
                f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
                f"Sec-WebSocket-Protocol: {offered}\r\n\r\n"
            ).encode()
        )
        return sock.recv(4096).split(b"\r\n", 1)[0].decode()


def test_foxglove_sdk_server_takes_only_the_sdk_subprotocol_name_as_docs_view_md_says() -> None:
    """foxglove-sdk's handshake has one compile-time name (rust/foxglove/src/websocket/handshake.rs) and
    start_server no option for another: a client offering only foxglove.websocket.v1 gets HTTP 400, one
    offering both names connects. When an SDK release changes this, this test says so (docs/view.md)."""
    import foxglove

    server = foxglove.start_server(port=0)
    try:
        assert _handshake(server.port, "foxglove.sdk.v1").startswith("HTTP/1.1 101")
        assert _handshake(server.port, "foxglove.websocket.v1").startswith("HTTP/1.1 400")
        assert _handshake(server.port, "foxglove.websocket.v1, foxglove.sdk.v1").startswith("HTTP/1.1 101")
    finally:
        server.stop()
