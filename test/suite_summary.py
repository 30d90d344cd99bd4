"""Where the suite's time went: a short summary at the end of every run (pytest_terminal_summary).

Tests by layer (pure layers; node processes; whole graphs: the markers of test/conftest.py), the ten
slowest, and the total. Works with and without xdist: it reads the reports the controller receives.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import pytest

LAYERS = (
    ("graph", "whole graphs (sim_plant and its nodes; two lanes, one graph at a time in each)"),
    ("integration", "node processes (one node or a few, over DDS)"),
    ("pure", "pure layers (no ROS process)"),
)
SLOWEST = 10
CACHE_KEY = "airdamper/test_seconds"
TIMELINE_KEY = "airdamper/test_timeline"  # nodeid -> [worker, start, stop] (s from the session's start)


def layer_of(keywords: Any) -> str:
    """The layer of a test from its markers: ``graph`` above ``integration`` above ``pure``."""
    if "graph" in keywords:
        return "graph"
    if "integration" in keywords:
        return "integration"
    return "pure"


@dataclass
class LayerTally:
    tests: int = 0
    failed: int = 0
    seconds: float = 0.0


@dataclass
class SuiteClock:
    """Per-test time (setup + call + teardown) as the reports come in, and the run's wall time."""

    started: float = field(default_factory=time.monotonic)
    seconds: dict[str, float] = field(default_factory=dict)
    layers: dict[str, str] = field(default_factory=dict)
    failed: set[str] = field(default_factory=set)
    timeline: dict[str, list[Any]] = field(default_factory=dict)
    started_epoch: float = field(default_factory=time.time)

    def add(self, report: pytest.TestReport) -> None:
        node = report.nodeid
        self.seconds[node] = self.seconds.get(node, 0.0) + report.duration
        self.layers.setdefault(node, layer_of(report.keywords))
        if report.failed:
            self.failed.add(node)
        gateway = getattr(getattr(report, "node", None), "gateway", None)
        worker = getattr(gateway, "id", "main")
        start, stop = getattr(report, "start", time.time()), getattr(report, "stop", time.time())
        span = self.timeline.setdefault(node, [worker, start - self.started_epoch, 0.0])
        span[2] = round(stop - self.started_epoch, 2)
        span[1] = round(min(span[1], start - self.started_epoch), 2)

    def lines(self) -> list[str]:
        tallies = {name: LayerTally() for name, _ in LAYERS}
        for node, seconds in self.seconds.items():
            tally = tallies[self.layers[node]]
            tally.tests += 1
            tally.seconds += seconds
            tally.failed += node in self.failed
        out = ["tests by layer (test time summed over workers):"]
        for name, what in LAYERS:
            t = tallies[name]
            failed = f", {t.failed} failed" if t.failed else ""
            out.append(f"  {name:<12} {t.tests:4d} tests {t.seconds:8.1f} s{failed}  {what}")
        out.append(f"slowest {SLOWEST}:")
        ranked = sorted(self.seconds.items(), key=lambda item: item[1], reverse=True)[:SLOWEST]
        out += [f"  {seconds:7.1f} s  {self.layers[node]:<11}  {node}" for node, seconds in ranked]
        wall = time.monotonic() - self.started
        summed = sum(self.seconds.values())
        tests = len(self.seconds)
        out.append(f"total: {tests} tests, {summed:.1f} s of test time in {wall:.1f} s of wall time")
        return out


_clock = SuiteClock()


def pytest_sessionstart(session: pytest.Session) -> None:
    _clock.started = time.monotonic()
    _clock.started_epoch = time.time()


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    _clock.add(report)


def pytest_terminal_summary(terminalreporter: Any) -> None:
    if not _clock.seconds:
        return
    cache = getattr(terminalreporter.config, "cache", None)
    if cache is not None:
        cache.set(CACHE_KEY, {node: round(seconds, 2) for node, seconds in _clock.seconds.items()})
        cache.set(TIMELINE_KEY, _clock.timeline)
    terminalreporter.write_sep("=", "where the time went")
    for line in _clock.lines():
        terminalreporter.write_line(line)
