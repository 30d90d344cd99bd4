"""The declarative parameter tables and the ROS-free contract: defaults from the dataclasses, nested builds
validated by the dataclasses, and names that every node and the README agree on."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from airdamper_rig import contract
from airdamper_rig.control.cam import CAM_MOTOR_PARAMETERS, CamMotorConfig
from airdamper_rig.control.pressure_loop import PRESSURE_CONTROLLER_PARAMETERS, PressureControllerConfig
from airdamper_rig.devices.calibration import LVDT_CHANNEL_PARAMETERS, LvdtChannelConfig
from airdamper_rig.devices.link import BOARD_LINK_PARAMETERS, BoardLinkConfig
from airdamper_rig.estimation.pipeline import ESTIMATOR_PARAMETERS, EstimatorConfig
from airdamper_rig.model.geometry import GEOMETRY_PARAMETERS, RigGeometry
from airdamper_rig.parameters import ParameterSpec, ParameterTable, replace_paths
from airdamper_rig.sim.rig import FAULT_PARAMETERS, SIM_PARAMETERS, Faults, SimConfig
from airdamper_rig.sim.stepping import RUN_PARAMETERS, SimRunConfig

REPO = Path(__file__).resolve().parents[1]
TABLES = [
    (SIM_PARAMETERS, SimConfig()),
    (FAULT_PARAMETERS, Faults()),
    (RUN_PARAMETERS, SimRunConfig()),
    (BOARD_LINK_PARAMETERS, BoardLinkConfig()),
    (CAM_MOTOR_PARAMETERS, CamMotorConfig()),
    (LVDT_CHANNEL_PARAMETERS, LvdtChannelConfig()),
    (ESTIMATOR_PARAMETERS, EstimatorConfig(natural_frequency_hz=2.5)),
    (GEOMETRY_PARAMETERS, RigGeometry()),
    (PRESSURE_CONTROLLER_PARAMETERS, PressureControllerConfig.for_rig(RigGeometry())),
]


@pytest.mark.parametrize(("table", "config"), TABLES)
def test_defaults_come_from_the_dataclass_and_lie_in_range(table: ParameterTable, config: object) -> None:
    values = table.values_of(config)
    assert table.build(config, values) == config  # writing the defaults back changes nothing
    for name, spec in table.items():
        value = values[name]
        maximum = values[spec.maximum] if isinstance(spec.maximum, str) else spec.maximum
        if spec.minimum is not None and not isinstance(value, bool):
            assert spec.minimum <= value <= maximum, (name, value)
        assert spec.description and spec.dynamic == (not spec.read_only)


def test_sim_parameters_reach_nested_fields_and_the_shared_lvdt_ones_both_sensors() -> None:
    config = SIM_PARAMETERS.build(
        SimConfig(),
        {
            "plant.sprung_mass_kg": 5.0,  # the true (simulated) rig; the /** geometry is declared apart
            "eccentricity_m": 2e-3,
            "lvdt_noise_rms_m": 1e-5,
            "lvdt_sprung_offset_m": 1e-3,
        },
    )
    assert config.plant.geometry.sprung_mass_kg == 5.0 and config.plant.eccentricity_m == 2e-3
    assert config.lvdt_base.noise_rms_m == config.lvdt_sprung.noise_rms_m == 1e-5
    assert config.lvdt_base.offset_m == 0.0 and config.lvdt_sprung.offset_m == 1e-3
    assert config.pressure == SimConfig().pressure


def test_a_bad_value_is_refused_by_the_dataclass_with_its_own_reason() -> None:
    with pytest.raises(ValueError, match="model must be one of"):
        SIM_PARAMETERS.build(SimConfig(), {"model": "maxwell"})
    with pytest.raises(ValueError, match="unknown board"):
        FAULT_PARAMETERS.build(Faults(), {"fault_serial_garbage": "toaster"})
    with pytest.raises(ValueError, match="must not exceed cylinder_bore_m"):
        GEOMETRY_PARAMETERS.build(RigGeometry(), {"piston_diameter_m": 0.05})
    with pytest.raises(ValueError, match="min_frequency_hz"):
        ESTIMATOR_PARAMETERS.build(EstimatorConfig(natural_frequency_hz=2.5), {"min_frequency_hz": 30.0})
    # several paths change at once: validated once, on the final values (bore and piston grow together)
    grown = GEOMETRY_PARAMETERS.build(RigGeometry(), {"piston_diameter_m": 0.05, "cylinder_bore_m": 0.05})
    assert grown.piston_diameter_m == 0.05


def test_table_operations() -> None:
    table = ParameterTable([ParameterSpec("a_m", "a [m]", 0.0, 1.0), ParameterSpec("b", "b", read_only=True)])
    assert list(table) == ["a_m", "b"] and table["b"].read_only and table["a_m"].dynamic
    assert list(table.mapped(name=lambda n: f"plant.{n}")) == ["plant.a_m", "plant.b"]
    assert table.nested("inner")["a_m"].paths == ("inner.a_m",)
    assert all(s.read_only for s in table.nested("inner", read_only=True).values())
    assert list(table.without("b")) == ["a_m"] and list(table.select("b")) == ["b"]
    with pytest.raises(ValueError, match="twice"):
        table + table.select("b")


def test_replace_paths_keeps_what_is_not_named() -> None:
    config = replace_paths(SimConfig(), {"plant.geometry.pipe_length_m": 2.0, "seed": 3})
    assert config.seed == 3 and config.plant.geometry.pipe_length_m == 2.0
    assert config.plant.eccentricity_m == SimConfig().plant.eccentricity_m
    assert config.lvdt_base == SimConfig().lvdt_base


def test_every_default_lives_once_rig_yaml_agrees_with_the_dataclasses() -> None:
    """config/rig.yaml may set the lab's values; where it repeats a default, the values agree."""
    doc = yaml.safe_load((REPO / "config" / "rig.yaml").read_text())
    sections = {
        "cam_motor": (CAM_MOTOR_PARAMETERS, CamMotorConfig()),
        "lvdt_base": (LVDT_CHANNEL_PARAMETERS, LvdtChannelConfig(joint_name="base")),
        "lvdt_sprung": (LVDT_CHANNEL_PARAMETERS, LvdtChannelConfig(joint_name="sprung_mass")),
        "transmissibility_estimator": (ESTIMATOR_PARAMETERS, EstimatorConfig(natural_frequency_hz=2.5)),
        "/**": (GEOMETRY_PARAMETERS, RigGeometry()),
        "pressure_controller": (
            PRESSURE_CONTROLLER_PARAMETERS,
            PressureControllerConfig.for_rig(RigGeometry()),
        ),
    }
    for section, (table, config) in sections.items():
        defaults = table.values_of(config)
        for name, value in doc[section]["ros__parameters"].items():
            if name in defaults:
                assert (
                    value == pytest.approx(defaults[name])
                    if isinstance(value, float)
                    else value == defaults[name]
                )


def test_every_estimator_setting_in_rig_yaml_is_a_declared_parameter() -> None:
    """A setting the node does not declare is dropped by rclpy without a word (a merge once left
    transient_fit, settle_bias_rel and max_variance_inflation undeclared)."""
    import dataclasses

    fields = {f.name for f in dataclasses.fields(EstimatorConfig)} - {"natural_frequency_hz"}
    assert set(ESTIMATOR_PARAMETERS.keys()) == fields  # natural_frequency_hz comes from the geometry
    doc = yaml.safe_load((REPO / "config" / "rig.yaml").read_text())
    assert set(doc["transmissibility_estimator"]["ros__parameters"]) <= fields


def test_contract_topics_are_the_readme_topics() -> None:
    readme = (REPO / "README.md").read_text()
    documented = set(re.findall(r"^\| `(/[a-z_/]+)`", readme, re.M))
    documented |= {"/damper/k"}  # documented together with /damper/zeta_a in one row
    assert {t.name for t in contract.TOPICS} == documented
    assert contract.lvdt_topic_name("lvdt_base") == contract.LVDT_BASE.name
    assert contract.lvdt_topic_name("lvdt_sprung") == contract.LVDT_SPRUNG.name
    assert (
        contract.lvdt_joint_name("lvdt_sprung") == "sprung_mass" and contract.lvdt_joint_name("lvdt_x") == "x"
    )
    assert (
        contract.LVDT_QOS.reliable and contract.LVDT_QOS.depth >= contract.MAX_LVDT_RATE_HZ
    )  # >= 1 s of samples
    assert contract.TRANSMISSIBILITY_CURVE.qos.transient_local


@pytest.mark.parametrize("t_s", [0.0, 1e-9, 0.5, 1.999999999, 1234.000000001, 1.7e9 + 0.25])
def test_stamp_round_trip(t_s: float) -> None:
    sec, nanosec = contract.stamp_parts(t_s)
    assert 0 <= nanosec < contract.NS_PER_S
    stamp = type("Stamp", (), {"sec": sec, "nanosec": nanosec})()
    assert contract.stamp_s(stamp) == pytest.approx(t_s, abs=1e-9 + 4e-16 * t_s)  # a few ulp
    assert sec * contract.NS_PER_S + nanosec == round(t_s * 1e9)


def test_dds_isolation_default_keeps_a_users_choice() -> None:
    from airdamper_rig.net.isolation import ensure_dds_isolation

    env: dict[str, str] = {}
    ensure_dds_isolation(env)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}
    ensure_dds_isolation(env)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"


def test_diagnostic_levels_are_the_ros_bytes() -> None:
    assert [level.code for level in contract.Level] == [0, 1, 2, 3]
    assert contract.Level("WARN") is contract.Level.WARN and contract.Level.ERROR == "ERROR"
