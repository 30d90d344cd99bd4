"""The unit lane's list of long pure tests names tests that exist (test/unit_lane.py)."""

from __future__ import annotations

import re
from pathlib import Path

from unit_lane import LONG_PURE_TESTS

REPO = Path(__file__).resolve().parents[1]


def test_every_long_test_named_exists() -> None:
    missing = []
    for name in sorted(LONG_PURE_TESTS):
        path, function = name.split("::")[:2]
        source = REPO / path
        if not source.is_file() or not re.search(
            rf"^(\s*(async\s+)?(def|class)\s+{re.escape(function)}\b|{re.escape(function)}\s*=)",
            source.read_text(),
            re.M,
        ):
            missing.append(name)
    assert not missing, f"test/unit_lane.py names tests that do not exist: {missing}"
