"""Figures a graph test measures (reaction times, peak velocities): printed, so `pytest -s` shows
them, and, where the environment variable FIGURES_ENV names a file, appended to it as one JSON
line each. benchmarks/fault_reactions.py runs the fault tests with it set and writes the figures
into docs/faults.md.
"""

import json
import os
from pathlib import Path

FIGURES_ENV = "TDCR_TEST_FIGURES"


def report_figures(text: str, figures: dict[str, float]) -> None:
    """Print `text` and record each of `figures` ({name: value}, e.g. {"driver_killed.zero_ms": 41.0})."""
    print(text)
    path = os.environ.get(FIGURES_ENV)
    if path:
        with open(path, "a") as f:
            for name, value in figures.items():
                f.write(json.dumps({"name": name, "value": float(value)}) + "\n")


def read_figures(path) -> dict[str, list[float]]:
    """{name: [values, in the order recorded]} of a file report_figures appended to."""
    values = {}
    for line in Path(path).read_text().splitlines():
        record = json.loads(line)
        values.setdefault(record["name"], []).append(record["value"])
    return values
