"""Run every bench/bench_<topic>.py (or those named on the command line) and write the results.

Each module exposes ``run() -> dict`` (JSON-serialisable; a "markdown" key, if present, is a ready table).
Results: bench/results/<topic>.json per topic and bench/results/RESULTS.md (all topics, with the machine).
"""

from __future__ import annotations

import importlib
import json
import os
import platform
import sys
import time
from pathlib import Path

BENCH_DIR = Path(__file__).resolve().parent
RESULTS_DIR = BENCH_DIR / "results"


def machine_description() -> dict[str, str]:
    """CPU model, core count, memory, Python and OS of the machine the numbers came from."""
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem_gib = "unknown"
    try:
        pages = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        mem_gib = f"{pages / 2**30:.0f} GiB"
    except (ValueError, OSError):
        pass
    return {
        "cpu": cpu,
        "cores": str(os.cpu_count()),
        "memory": mem_gib,
        "python": platform.python_version(),
        "os": platform.platform(),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }


def topics(selected: list[str]) -> list[str]:
    found = sorted(p.stem.removeprefix("bench_") for p in BENCH_DIR.glob("bench_*.py"))
    return [t for t in found if not selected or t in selected]


def machine_line(machine: dict[str, str]) -> str:
    return (
        f"{machine['cpu']}, {machine['cores']} cores, {machine['memory']}, Python {machine['python']}, "
        f"{machine['os']} ({machine['date']})"
    )


def write_results_md() -> None:
    """RESULTS.md from every results/<topic>.json, each section with the machine and date it ran on (a
    topic re-run alone, ``make bench ARGS=topic``, replaces only its own section)."""
    sections = ["# Benchmark results\n"]
    for path in sorted(RESULTS_DIR.glob("*.json")):
        result = json.loads(path.read_text())
        machine = result.get("machine")
        ran_on = f"Machine: {machine_line(machine)}.\n\n" if isinstance(machine, dict) else ""
        sections.append(f"## {path.stem}\n\n{ran_on}{result.get('markdown', '')}\n")
    (RESULTS_DIR / "RESULTS.md").write_text("\n".join(sections))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    RESULTS_DIR.mkdir(exist_ok=True)
    machine = machine_description()
    for topic in topics(argv):
        print(f"== bench {topic}", flush=True)
        start = time.perf_counter()
        result = importlib.import_module(f"bench.bench_{topic}").run()
        result["wall_time_s"] = round(time.perf_counter() - start, 2)
        result["machine"] = machine
        (RESULTS_DIR / f"{topic}.json").write_text(json.dumps(result, indent=2, default=str) + "\n")
        print(result.get("markdown", json.dumps(result, default=str)), flush=True)
        write_results_md()  # after each topic: a long run stopped halfway keeps what it measured
    return 0


if __name__ == "__main__":
    sys.exit(main())
