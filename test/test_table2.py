"""``softarm table2`` (issue 14): the paper's Table 2 beside both models, in this package's frame.

The CC column is checked against the closed form of docs/model.md "number 2" (the CC model ignores gravity
and the tip mass, so with Table 3's parameters its 0.4 bar row is number 2's arc), the Cosserat column
against the physics (gravity +z and the tip mass pull the tip down and straighten the bend), the paper's
printed numbers against their stated mapping, and the calibration to the experimental column against the
error it started from.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

SOFTARM = str(Path(sys.executable).parent / "softarm")
PRINTED = {0.4: ((30, 13), (23, 13), (30, 13)), 0.6: ((44, 16), (38, 16), (47, 17))}  # Table 2 as printed


def test_table2_json():
    proc = subprocess.run([SOFTARM, "table2", "--json"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert set(out) == {"rows", "notes", "calibration"}
    assert [r["pressure_bar"] for r in out["rows"]] == [0.4, 0.6]
    for row in out["rows"]:
        assert set(row) == {"pressure_bar", "cosserat_mm", "cc_mm", "paper"}
        assert set(row["paper"]) == {"cosserat_mm", "cc_mm", "experiment_mm"}
        for xz in (row["cosserat_mm"], row["cc_mm"], *row["paper"].values()):
            assert len(xz) == 2 and all(np.isfinite(xz))
        # the paper's numbers, mapped as the notes say: x_here = -x_paper, z_here = L0 + z_paper
        for key, printed in zip(("cosserat_mm", "cc_mm", "experiment_mm"), PRINTED[row["pressure_bar"]]):
            assert row["paper"][key] == [-printed[0], 170.0 + printed[1]]
        # gravity and the tip mass: the Cosserat tip lower (+z) and less bent than the load-free CC arc
        assert row["cosserat_mm"][1] > row["cc_mm"][1] and row["cc_mm"][0] < row["cosserat_mm"][0] < 0
    # CC at 0.4 bar is number 2 (P2 = P3 = 40 kPa): x = -5.80722 mm, z = 190.22739 mm
    assert np.allclose(out["rows"][0]["cc_mm"], [-5.80722, 190.22739], atol=1e-5)
    # the erratum: Table 3 gives about 5.8 mm where the paper prints 30 mm
    assert abs(out["rows"][0]["cc_mm"][0]) < 0.25 * 30
    notes = " ".join(out["notes"])
    assert "x_here = -x_paper" in notes and "z_here = L0 + z_paper" in notes
    cal = out["calibration"]
    assert set(cal["parameters"]) == {"arm.youngs_modulus", "arm.second_moment"}
    assert cal["residual_rms_after_m"] < 0.05 * cal["residual_rms_before_m"]
    # the fitted model reproduces the experimental column to within 1 mm
    for row, xz in zip(out["rows"], cal["fitted_mm"]):
        assert np.allclose(xz, row["paper"]["experiment_mm"], atol=1.0)
    assert "cannot be separated" in cal["identifiable"]
