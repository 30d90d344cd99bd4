"""Which port each node gets: a params file's `port` (the ports file of `airdamper boards`) wins over the
ports the sim graph generates, and its `sim_plant.device_dir` moves the links (no processes started)."""

from __future__ import annotations

from pathlib import Path

import yaml

from airdamper_rig.bringup.graph import Graph, parameters_set_in


def _params(path: Path, doc: dict) -> Path:
    path.write_text(yaml.safe_dump(doc))
    return path


def test_parameters_set_in_reads_node_sections_later_files_winning(tmp_path: Path) -> None:
    first = _params(tmp_path / "a.yaml", {
        "/**": {"ros__parameters": {"port": "/dev/nothing"}},
        "lvdt_base": {"ros__parameters": {"port": "/dev/ttyUSB1", "offset_m": 0.0}},
        "/cam_motor": {"ros__parameters": {"port": "/dev/ttyUSB0"}},
    })  # fmt: skip
    second = _params(tmp_path / "b.yaml", {"lvdt_base": {"ros__parameters": {"port": "/dev/ttyUSB3"}}})
    broken = tmp_path / "broken.yaml"
    broken.write_text("lvdt_base: [")
    found = parameters_set_in([first, second, broken], ("port",))
    assert found == {"lvdt_base": {"port": "/dev/ttyUSB3"}, "cam_motor": {"port": "/dev/ttyUSB0"}}


def test_a_ports_file_wins_over_the_generated_sim_ports(tmp_path: Path) -> None:
    devices = tmp_path / "rig" / "devices"
    ports = _params(tmp_path / "ports.yaml", {
        "sim_plant": {"ros__parameters": {"device_dir": str(devices)}},
        "lvdt_base": {"ros__parameters": {"port": str(devices / "ttyUSB2")}},
        "lvdt_sprung": {"ros__parameters": {"port": str(devices / "ttyUSB0")}},
    })  # fmt: skip
    graph = Graph(tmp_path / "run", sim=True, params_files=[ports])
    assert graph.devices_dir == devices
    assert graph.ports["lvdt_base"] == str(devices / "ttyUSB2")
    assert graph.ports["lvdt_sprung"] == str(devices / "ttyUSB0")
    assert graph.ports["cam_motor"] == str(devices / "cam_motor")  # not in the file: generated
    generated = yaml.safe_load((tmp_path / "run" / "params" / "graph.yaml").read_text())
    assert "port" not in generated.get("lvdt_base", {}).get("ros__parameters", {})
    assert generated["cam_motor"]["ros__parameters"]["port"] == str(devices / "cam_motor")
    assert "device_dir" not in generated.get("sim_plant", {}).get("ros__parameters", {})


def test_without_a_ports_file_every_port_is_the_run_folders_board_link(tmp_path: Path) -> None:
    graph = Graph(tmp_path / "run", sim=True)
    assert graph.devices_dir == (tmp_path / "run" / "devices").resolve()
    assert graph.ports == {
        node: str(graph.devices_dir / board)
        for node, board in {"cam_motor": "cam_motor", "lvdt_base": "lvdt_base", "lvdt_sprung": "lvdt_sprung",
                            "pressure_controller": "pressure"}.items()
    }  # fmt: skip
