"""What a run of the graph reports, as data: the nodes' final status files (JSON, written as they exit) and the
recorder's own count in the recording's metadata. Nothing here reads log text.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..bag.reader import BagReader
from ..errors import BagReadError

__all__ = ["reached_end", "read_status", "read_statuses", "recording_summary"]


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
