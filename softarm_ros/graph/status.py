"""What a run of the graph reports, as data: the nodes' final status files (JSON, written as they exit), the
recorder's own count in the recording's metadata and the regulator emulator's command log (JSON lines). Nothing here
reads log text.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..bag.reader import BagReader
from ..errors import BagReadError
from ..hil.emulator import read_log

if TYPE_CHECKING:  # annotations only
    from .params import RegulatorEmulation

__all__ = ["emulator_status", "reached_end", "read_status", "read_statuses", "recording_summary"]


def read_status(path: str | Path) -> dict[str, Any] | None:
    """Return a node's final status (its ``status_file``), or None when it wrote none (or none that parses)."""
    try:
        status = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return status if isinstance(status, dict) else None


def read_statuses(files: Mapping[str, str | Path]) -> dict[str, dict[str, Any]]:
    """Return the final status of every node that wrote one (node -> status)."""
    out = {}
    for name, path in files.items():
        status = read_status(path)
        if status is not None:
            out[name] = status
    return out


def reached_end(status_file: str | Path) -> bool:
    """Whether the simulator's status file (written as it exits) says it reached the end of the run.

    Data, not log text: the pipe's last lines may still be on their way when the process is gone.
    """
    return bool((read_status(status_file) or {}).get("finished"))


def recording_summary(path: str | Path) -> tuple[str, bool]:
    """Return the summary line of a recording (the recorder's own count in its metadata) and whether it is whole.

    The recorder counts what it received and wrote, and the publishers' sequence numbers it never saw (messages
    the graph published and it did not get: a starved recorder behind a full publisher history).
    """
    try:
        with BagReader(path) as bag:
            meta = bag.metadata_dict("softarm_recorder")
    except BagReadError as exc:
        return f"recording WARN: cannot read it back ({exc})", False
    if not meta:
        return f"recording WARN: {path} has no recorder summary (the recorder did not finish it)", False
    received, written, lost = (int(meta.get(k, 0)) for k in ("received", "written", "lost_by_sequence"))
    whole = lost == 0 and written == received
    text = f"{written} of {received} received messages written, {lost} lost to publisher sequence gaps"
    if whole:
        return f"recording ok: {text}", True
    return (
        f"recording WARN: {text} (the recorder could not keep up with the loop on this machine; "
        "docs/graph.md, Priorities)"
    ), False


def emulator_status(log: str | Path, emulation: RegulatorEmulation, exit_status: int | None) -> dict[str, Any]:
    """Return the regulator emulator's status from its command log: what reached it, what it refused, its own vents.

    Parameters
    ----------
    log:
        Its JSON-lines command log (none written: every count 0).
    emulation:
        Its lag and dead time (reported beside the counts).
    exit_status:
        How it exited (None: still running).

    Returns
    -------
    ``{"node", "tau", "dead_time", "sets", "vents", "invalid", "watchdog_vents", "exit_status"}``.
    """
    try:
        entries = read_log(log)
    except (OSError, UnicodeDecodeError):
        entries = []
    valid = [e for e in entries if isinstance(e, dict) and e.get("valid") is True]
    return {
        "node": "regulator_emulator",
        "tau": emulation.tau,
        "dead_time": emulation.dead_time,
        "sets": sum(1 for e in valid if e.get("verb") == "SET"),
        "vents": sum(1 for e in valid if e.get("verb") == "VENT"),
        "invalid": sum(1 for e in entries if isinstance(e, dict) and e.get("valid") is False),
        "watchdog_vents": sum(1 for e in entries if isinstance(e, dict) and e.get("fault") == "device_watchdog_vent"),
        "exit_status": exit_status,
    }
