"""scripts/arch.py (``make arch``) on a small package written here: it finds what it is meant to find."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "arch.py"


@pytest.fixture(scope="module")
def arch():
    spec = importlib.util.spec_from_file_location("arch", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["arch"] = module
    spec.loader.exec_module(module)
    return module


def write(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = root / "airdamper_rig" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


def test_a_clean_package_counts_zero(arch, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = write(
        tmp_path,
        {
            "__init__.py": "",
            "contract.py": "NAMES = ()\n",
            "net/__init__.py": "",
            "net/env.py": "from airdamper_rig.contract import NAMES\n",
            "nodes/__init__.py": "",
            "nodes/rclpy_adapter.py": "import rclpy\n\ndef f(node):\n    return node._time_source\n",
            "nodes/thing.py": "import rclpy\n\nclass N:\n    def __init__(self):\n        self._mine = 1\n"
            "    def g(self):\n        return self._mine\n",
        },
    )
    assert arch.main(["--root", str(root)]) == 0
    assert (
        "import cycles: 0; modules importing rclpy outside the allowed layers: 0; private-attribute uses "
        "outside the adapter (in rclpy modules): 0" in capsys.readouterr().out
    )


def test_a_lazy_import_circle_rclpy_in_a_pure_layer_and_a_private_rclpy_attribute_are_found(
    arch,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    root = write(
        tmp_path,
        {
            "__init__.py": "",
            "contract.py": "def f():\n    from airdamper_rig.net.env import g\n    return g\n",
            "net/__init__.py": "",
            "net/env.py": "from airdamper_rig.contract import f\n",
            "model/__init__.py": "",
            "model/plant.py": "def h():\n    import rclpy\n",
            "nodes/__init__.py": "",
            "nodes/recorder.py": "from rclpy.node import Node\n\nclass R(Node):\n"
            "    def tick(self, t):\n        self._time_source.clock_callback(t)\n",
        },
    )
    assert arch.main(["--root", str(root)]) == 1
    out = capsys.readouterr().out
    assert "import cycle: contract <-> net.env" in out
    assert "rclpy imported outside nodes/, bringup/, cli/, rosclient.py: model.plant (line 2)" in out
    assert "nodes.recorder:5 self._time_source" in out
    assert "import cycles: 1; modules importing rclpy outside the allowed layers: 1;" in out


def test_an_import_up_the_layer_order_and_a_package_in_no_layer_are_found(
    arch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = write(
        tmp_path,
        {
            "__init__.py": "",
            "estimation/__init__.py": "",
            "estimation/sinefit.py": "Z95 = 1.96\n",
            "model/__init__.py": "",
            "model/fit.py": "def f():\n    from airdamper_rig.estimation.sinefit import Z95\n",
            "gadgets/__init__.py": "",
        },
    )
    assert arch.main(["--root", str(root)]) == 1
    out = capsys.readouterr().out
    assert "import up the layer order: model.fit -> estimation.sinefit" in out
    assert "module in no layer (scripts/arch.py LAYERS): gadgets" in out
    assert "imports up the layer order: 1; modules in no layer: 1;" in out


def test_the_layer_table_of_the_doc_is_checked_and_written(
    arch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = write(tmp_path, {"__init__.py": "", "contract.py": "NAMES = ()\n"})
    doc = root / "docs" / "architecture.md"
    doc.parent.mkdir()
    doc.write_text(f"# A\n\n{arch.DOC_BEGIN}\n| stale |\n{arch.DOC_END}\n\nafter\n")
    assert arch.main(["--root", str(root)]) == 1
    assert "layer table differs from scripts/arch.py LAYERS" in capsys.readouterr().out
    assert arch.main(["--root", str(root), "--write-docs"]) == 0
    text = doc.read_text()
    assert arch.layer_table() in text and text.startswith("# A\n") and text.endswith("after\n")
    assert "| `cli/` |" in arch.layer_table()
