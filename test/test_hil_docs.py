"""docs/hil.md's commands run as written (issue 11, acceptance 7): every ``sh`` block after a
``<!-- tested: ... -->`` line is parsed from the document and run in bash from the repository root, so that the
document and the test cannot drift. Only the scratch paths change: ``/tmp/softarm-`` becomes the test's own
directory (parallel tests must not share a pty link); the ROS domain is the test's (``ROS_DOMAIN_ID``, set as the
document tells a user to set it).
"""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import pytest
from hil_util import BIN, commands, pressure_sets, read_log

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "hil.md"


def doc_blocks() -> dict[str, str]:
    """The tested blocks of docs/hil.md by name: ``<!-- tested: NAME -->`` then a fenced ``sh`` block."""
    text = DOC.read_text(encoding="utf-8")
    found = re.findall(r"<!-- tested: ([\w-]+) -->\s*```sh\n(.*?)```", text, flags=re.S)
    return dict(found)


def test_the_document_has_the_tested_blocks():
    blocks = doc_blocks()
    assert set(blocks) == {"by-hand", "bringup"}, blocks.keys()
    for block in blocks.values():
        assert "softarm regulator-emulator" in block and "softarm bringup" in block


@pytest.mark.parametrize("name", ["by-hand", "bringup"])
def test_hil_commands_run_as_written(tmp_path, ros_domain, name):
    """The block exits 0; pressures went through the emulated device (SETs above 5 kPa in its log) and it was
    vented at the end (the bridge's last words to it are a VENT)."""
    script = doc_blocks()[name].replace("/tmp/softarm-", f"{tmp_path}/softarm-")
    env = {**ros_domain, "PATH": f"{BIN}{os.pathsep}{ros_domain.get('PATH', os.environ.get('PATH', ''))}"}
    proc = subprocess.run(["bash", "-e", "-c", script], cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-4000:]
    assert "bringup: done" in out, out[-4000:]
    log = read_log(tmp_path / "softarm-regulators.jsonl")
    sets = pressure_sets(log)
    assert len(sets) > 20 and max(max(e["args"]) for e in sets) > 5e3, (len(sets), out[-2000:])
    assert commands(log)[-1]["verb"] == "VENT", commands(log)[-3:]
    if name == "bringup":  # the bridge came up through its lifecycle inside the graph
        assert "[regulator_bridge]" in out and "active: applying pressure commands" in out, out[-3000:]
        # issue 27, item 4: the documented run's loop check counted a period per 1 ms (7201 of 8001 "late", a
        # structural false alarm); on the states' own grid (solver.dt) the share is the machine's, not 90 %
        check = re.search(r"controller: loop check \S+.*?\((\d+) of (\d+) periods late", out)
        assert check and int(check.group(1)) < 0.5 * int(check.group(2)), out[-3000:]
