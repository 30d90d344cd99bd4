"""`airdamper param` as a separate process against live nodes over DDS (random domain).

The target is either an rclpy node in the test process that declares parameters with descriptors and a
refusing on-set callback (always available), or the real pressure_controller (when its module exists).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
import yaml
from conftest import CONFIG, VENV_BIN, wait_until

pytestmark = pytest.mark.integration
AIRDAMPER = str(VENV_BIN / "airdamper")


def airdamper(*args: str, timeout_s: float = 180.0) -> subprocess.CompletedProcess[str]:
    """A CLI call; service timeouts are generous (60 s) unless the test sets one (loaded machine)."""
    argv = [AIRDAMPER, *args] + ([] if "--timeout" in args else ["--timeout", "60"])
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s)


@pytest.fixture
def target(ros_probe):
    """Parameters on the probe node: a ranged double with a refusing callback, a read-only one, a string."""
    from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult

    node = ros_probe.node
    node.declare_parameter(
        "gain",
        0.5,
        ParameterDescriptor(
            description="a gain [-]",
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=2.0, step=0.0)],
        ),
    )
    node.declare_parameter("mass_kg", 4.0, ParameterDescriptor(description="mass [kg]", read_only=True))
    node.declare_parameter("label", "rig")
    node.declare_parameter("limits.upper_m", 0.01)

    def refuse_one(params):
        for p in params:
            if p.name == "gain" and p.value == 1.5:
                return SetParametersResult(successful=False, reason="gain 1.5 excites the rig resonance")
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(refuse_one)
    return node


def test_set_get_describe_list(target) -> None:
    done = airdamper("param", "set", "test_probe", "gain", "1.25")
    assert done.returncode == 0, done.stderr
    assert "Set parameter successful" in done.stdout
    assert target.get_parameter("gain").value == 1.25
    got = airdamper("param", "get", "/test_probe", "gain")
    assert got.returncode == 0 and got.stdout.strip() == "Double value is: 1.25", got
    # an integer for a double parameter is widened, as a user means it
    assert airdamper("param", "set", "test_probe", "gain", "1").returncode == 0
    assert target.get_parameter("gain").value == 1.0
    hidden = airdamper("param", "get", "test_probe", "label", "--hide-type")
    assert hidden.stdout.strip() == "rig"
    described = airdamper("param", "describe", "test_probe", "gain", "mass_kg")
    assert described.returncode == 0, described.stderr
    assert "Description: a gain [-]" in described.stdout and "Max value: 2.0" in described.stdout
    assert "Read only: true" in described.stdout
    listed = airdamper("param", "list", "test_probe").stdout.split()
    assert {"gain", "mass_kg", "label", "limits.upper_m", "use_sim_time"} <= set(listed)


def test_refused_set_prints_reason_and_keeps_value(target) -> None:
    refused = airdamper("param", "set", "test_probe", "gain", "1.5")
    assert refused.returncode == 1
    assert "gain 1.5 excites the rig resonance" in refused.stderr
    assert target.get_parameter("gain").value == 0.5
    out_of_range = airdamper("param", "set", "test_probe", "gain", "7.0")
    assert out_of_range.returncode == 1 and "gain" in out_of_range.stderr
    read_only = airdamper("param", "set", "test_probe", "mass_kg", "5.0")
    assert read_only.returncode == 1 and "read-only" in read_only.stderr
    wrong_type = airdamper("param", "set", "test_probe", "gain", "fast")
    assert wrong_type.returncode == 1 and "Setting parameter failed" in wrong_type.stderr
    missing = airdamper("param", "get", "test_probe", "nope")
    assert missing.returncode == 1 and "no parameter nope" in missing.stderr
    assert target.get_parameter("gain").value == 0.5


def test_unknown_node_is_a_clear_error(ros_domain) -> None:
    done = airdamper("param", "list", "no_such_node", "--timeout", "2")
    assert done.returncode == 1
    assert "no_such_node" in done.stderr and "Traceback" not in done.stderr


def test_dump_and_load_round_trip(target, tmp_path: Path) -> None:
    dumped = tmp_path / "dump.yaml"
    assert airdamper("param", "dump", "test_probe", "--output", str(dumped)).returncode == 0
    doc = yaml.safe_load(dumped.read_text())
    params = doc["/test_probe"]["ros__parameters"]
    assert params["gain"] == 0.5 and params["mass_kg"] == 4.0 and params["limits"]["upper_m"] == 0.01
    # unchanged read-only values are not re-set, so dump -> load succeeds
    params["gain"] = 0.75
    params["limits"]["upper_m"] = 0.02
    dumped.write_text(yaml.safe_dump(doc))
    loaded = airdamper("param", "load", "test_probe", str(dumped))
    assert loaded.returncode == 0, loaded.stderr
    assert target.get_parameter("gain").value == 0.75
    assert target.get_parameter("limits.upper_m").value == 0.02
    # a refused value in the file: the reason is printed, exit 1, the others still apply
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        yaml.safe_dump(
            {"/**": {"ros__parameters": {"label": "lab"}}, "test_probe": {"ros__parameters": {"gain": 1.5}}}
        )
    )
    refused = airdamper("param", "load", "test_probe", str(bad))
    assert refused.returncode == 1 and "excites the rig resonance" in refused.stderr
    assert target.get_parameter("label").value == "lab"
    assert target.get_parameter("gain").value == 0.75
    typo = tmp_path / "typo.yaml"
    typo.write_text(
        yaml.safe_dump(
            {
                "/**": {"ros__parameters": {"shared_only": 1.0}},
                "test_probe": {"ros__parameters": {"gian": 0.1}},
            }
        )
    )
    misspelt = airdamper("param", "load", "test_probe", str(typo))
    assert (
        misspelt.returncode == 1
        and "no parameter gian" in misspelt.stderr
        and "shared_only" in misspelt.stderr
    )
    broken = tmp_path / "broken.yaml"
    broken.write_text("test_probe: [1, 2\n")
    failed = airdamper("param", "load", "test_probe", str(broken))
    assert failed.returncode == 1 and "not valid YAML" in failed.stderr and "Traceback" not in failed.stderr


def test_load_atomic_applies_all_or_none(target, tmp_path: Path) -> None:
    """Plain load is not atomic (like ros2 param load): 2 of 3 applied, rc 1. --atomic: none, rc 1."""
    mixed = tmp_path / "mixed.yaml"
    values = {"label": "lab", "limits": {"upper_m": 0.03}, "gain": 1.5}  # gain 1.5 is refused
    mixed.write_text(yaml.safe_dump({"test_probe": {"ros__parameters": values}}))
    atomic = airdamper("param", "load", "test_probe", str(mixed), "--atomic")
    assert atomic.returncode == 1 and "excites the rig resonance" in atomic.stderr, atomic
    assert "none was set" in atomic.stderr and "Loaded 0 of 3" in atomic.stdout
    assert (
        target.get_parameter("label").value == "rig" and target.get_parameter("limits.upper_m").value == 0.01
    )
    plain = airdamper("param", "load", "test_probe", str(mixed))
    assert plain.returncode == 1 and "Loaded 2 of 3" in plain.stdout, plain
    assert target.get_parameter("label").value == "lab" and target.get_parameter("gain").value == 0.5
    values["gain"] = 0.25
    mixed.write_text(yaml.safe_dump({"test_probe": {"ros__parameters": values}}))
    ok = airdamper("param", "load", "test_probe", str(mixed), "--atomic")
    assert ok.returncode == 0 and "Loaded 1 of 1 changed parameters atomically" in ok.stdout, ok
    assert target.get_parameter("gain").value == 0.25


def test_pressure_controller_target_zeta_a(processes, ros_probe, tmp_path: Path) -> None:
    """The issue's case: a refused target_zeta_a prints the node's reason, exits 1, the old one stays."""
    processes.start(
        "pressure_controller",
        "--ros-args",
        "--params-file",
        str(CONFIG / "rig.yaml"),
        "-p",
        f"port:=loop://{tmp_path}",
        name="pressure_controller",
    )
    assert wait_until(
        lambda: "pressure_controller" in {n for n, _ in ros_probe.node.get_node_names_and_namespaces()}, 60
    )
    ok = airdamper("param", "set", "pressure_controller", "target_zeta_a", "0.25")
    assert ok.returncode == 0, ok.stderr + processes.log("pressure_controller")
    assert (
        airdamper("param", "get", "pressure_controller", "target_zeta_a", "--hide-type").stdout.strip()
        == "0.25"
    )
    refused = airdamper("param", "set", "pressure_controller", "target_zeta_a", "-3.0")
    assert refused.returncode == 1
    assert refused.stderr.startswith("Setting parameter failed:") and "target_zeta_a" in refused.stderr
    assert (
        airdamper("param", "get", "pressure_controller", "target_zeta_a", "--hide-type").stdout.strip()
        == "0.25"
    )
