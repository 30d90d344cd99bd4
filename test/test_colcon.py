"""`colcon build` (colcon from the venv) installs the six executables to lib/airdamper_rig, and
`airdamper run` resolves them from there through AMENT_PREFIX_PATH, as `ros2 run` would."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
from pathlib import Path

import pytest
from conftest import REPO, VENV_BIN, wait_until

from airdamper_rig.bringup.ament import resolve_executable, share_directory

pytestmark = pytest.mark.integration
SIX = (
    "cam_motor",
    "lvdt_publisher",
    "pressure_controller",
    "transmissibility_estimator",
    "sim_plant",
    "bag_recorder",
)
SOURCES = ("package.xml", "setup.py", "setup.cfg", "resource", "airdamper_rig", "config", "launch")


@pytest.fixture(scope="module")
def install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A colcon build of a snapshot of the package (so the build never touches the working tree)."""
    root = tmp_path_factory.mktemp("colcon")
    src = root / "src" / "airdamper_rig"
    src.mkdir(parents=True)
    for name in SOURCES:
        path = REPO / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        elif path.exists():
            shutil.copy2(path, src / name)
    env = dict(os.environ, PATH=f"{VENV_BIN}{os.pathsep}{os.environ['PATH']}")
    layout = ["--build-base", "build", "--install-base", "install"]
    done = subprocess.run(
        [str(VENV_BIN / "colcon"), "--log-base", "log", "build", "--base-paths", "src", *layout],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    prefix = root / "install" / "airdamper_rig"
    # as `make colcon` does: the plant's machine code compiled once into the install, not at the first start
    site = [*prefix.glob("lib/python3*/site-packages"), *prefix.glob("local/lib/python3*/dist-packages")][0]
    compiled = subprocess.run(
        [str(VENV_BIN / "python"), "-c", "import airdamper_rig.model.plant"],
        env=dict(os.environ, PYTHONPATH=str(site)),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert compiled.returncode == 0, compiled.stderr[-3000:]
    return prefix


def test_six_executables_in_lib(install: Path) -> None:
    lib = install / "lib" / "airdamper_rig"
    for exe in SIX:
        assert (lib / exe).is_file() and os.access(lib / exe, os.X_OK), exe
    assert (install / "share" / "airdamper_rig" / "config" / "rig.yaml").is_file()
    assert (install / "share" / "airdamper_rig" / "launch" / "rig.launch.py").is_file()
    assert (install / "share" / "ament_index" / "resource_index" / "packages" / "airdamper_rig").is_file()


def test_airdamper_run_resolves_from_the_install(install: Path) -> None:
    env = dict(os.environ, AMENT_PREFIX_PATH=str(install))
    for exe in SIX:
        resolved = resolve_executable(exe, environ=env)
        assert resolved.argv == (str(install / "lib" / "airdamper_rig" / exe),)
        assert resolved.source == f"ament:{install}"
    assert share_directory(environ=env) == install / "share" / "airdamper_rig"
    which = subprocess.run(
        [str(VENV_BIN / "airdamper"), "run", "--which", "cam_motor"], env=env, capture_output=True, text=True
    )
    assert which.stdout.startswith(f"ament:{install}: {install}/lib/airdamper_rig/cam_motor"), which
    # the installed CLI script really runs (and gets our arguments)
    done = subprocess.run(
        [str(VENV_BIN / "airdamper"), "run", "airdamper", "up", "--restart-limit", "-1"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2 and "--restart-limit must be >= 0" in done.stderr


def test_installed_node_runs_from_the_install(install: Path, ros_probe, tmp_path: Path) -> None:
    env = dict(os.environ, AMENT_PREFIX_PATH=str(install))
    params = ["-p", f"device_dir:={tmp_path}", "-p", "publish_clock:=false"]
    proc = subprocess.Popen(
        [
            str(VENV_BIN / "airdamper"),
            "run",
            "sim_plant",
            "--ros-args",
            "-r",
            "__node:=colcon_plant",
            *params,
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        names = lambda: {n for n, _ in ros_probe.node.get_node_names_and_namespaces()}  # noqa: E731
        assert wait_until(lambda: "colcon_plant" in names(), 90)
        cmdline = Path(f"/proc/{proc.pid}/cmdline").read_bytes().decode()
        assert f"{install}/lib/airdamper_rig/sim_plant" in cmdline
        environ = Path(f"/proc/{proc.pid}/environ").read_bytes().decode(errors="replace")
        assert f"{install}/lib/python" in environ  # PYTHONPATH of the install, as its setup.bash would set
        proc.send_signal(signal.SIGINT)
        assert proc.wait(60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
