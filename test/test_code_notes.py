"""Comments say why and point to docs/ (the rule: docs/architecture.md): the code carries no dated figures, no
timings and no issue numbers, which go stale; docs/benchmarks.md and docs/engine.md hold the evidence."""

from __future__ import annotations

import re
from pathlib import Path

import softarm_ros

PACKAGE = Path(softarm_ros.__file__).resolve().parent
LAUNCH = Path(__file__).resolve().parent.parent / "launch"

STALE = {
    "a date": re.compile(r"\b20\d\d-\d\d-\d\d\b"),
    "a timing": re.compile(r"\b\d+(?:\.\d+)? ?(?:us|µs)\b|\b\d+(?:\.\d+)? ?ms (?:a|per) (?:step|call|period)\b"),
    "a speed-up figure": re.compile(r"\b\d+(?:\.\d+)?x (?:faster|slower|real time|against)\b"),
    "an issue number": re.compile(r"\b(?:[Ii]ssues?|[Tt]asks?) #?\d+\b|\bsession \d+\b"),
}


def _sources() -> list[Path]:
    files = [p for p in PACKAGE.rglob("*") if p.suffix in (".py", ".c", ".h")] + sorted(LAUNCH.glob("*.py"))
    assert len(files) > 50
    return files


def test_no_dated_figures_timings_or_issue_numbers_in_the_code():
    bad = [
        f"{p.relative_to(PACKAGE.parent)}:{n}: {what}: {line.strip()[:100]}"
        for p in _sources()
        for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
        for what, rx in STALE.items()
        if rx.search(line)
    ]
    assert not bad, "\n".join(bad)


def test_the_patterns_find_what_they_are_for():
    samples = {
        "a date": "# measured on 2026-12-18",
        "a timing": "# 0.37 us against 0.78 us",
        "a speed-up figure": "# the cantilever is 74x faster",
        "an issue number": "# see issue 12",
    }
    for what, text in samples.items():
        assert STALE[what].search(text), what
    assert not any(rx.search("dt = 1e-3  # s, the time step (docs/engine.md)") for rx in STALE.values())
