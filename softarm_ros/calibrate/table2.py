"""The paper's Table 2 (section 5-1, Fig. 6): tip of the bent arm, chambers 2 and 3 at 0.4 and 0.6 bar.

The Cosserat model and the constant-curvature (CC) model are evaluated with the given parameters (Table 3
by default) beside the paper's printed Cosserat, CC and experimental values, all in this package's frame:

- x: the paper's x is positive towards the bend; chambers 2 and 3 sit at +x/2 in the body frame
  (docs/model.md, Conventions), so pressurising them bends the arm towards chamber 1, i.e. -x here:
  x_here = -x_paper.
- z: the paper prints z = 13 and 16 mm, which cannot be the tip's distance from the base (the arm is
  170 mm long). We read it as the tip's axial displacement from the unactuated straight arm,
  z_here = L0 + z_paper; that reading is an assumption (it could be measured from the rest pose under the
  tip mass, 2 mm lower, or from another reference in the photographs), and the paper's Cosserat, CC and
  experimental z are identical, so its z column was probably not computed by each model.

With Table 3's parameters the closed form of docs/model.md "number 2" gives about 5.8 mm at 0.4 bar where
the paper prints 30 mm: the table cannot be reproduced, and the difference is reported, not tuned away.
The calibration fits E (set by the extension, E*A, through z) and the second moment as one factor (the
bending, E*I, through x) to the four experimental numbers.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ..arm import ArmParameters
from ..config import settings
from ..model import CosseratArm
from ..model.cc import ConstantCurvatureArm
from .data import StaticData
from .fit import FitResult, fit
from .keys import parse_keys

__all__ = ["FIT_KEYS", "PAPER", "PRESSURES_BAR", "calibrate_to_experiment", "paper_in_frame", "table2"]

PRESSURES_BAR = (0.4, 0.6)
# Table 2 as printed: (x, z) in mm, the paper's frame
PAPER = {
    0.4: {"cosserat_mm": (30.0, 13.0), "cc_mm": (23.0, 13.0), "experiment_mm": (30.0, 13.0)},
    0.6: {"cosserat_mm": (44.0, 16.0), "cc_mm": (38.0, 16.0), "experiment_mm": (47.0, 17.0)},
}
FIT_KEYS = ("arm.youngs_modulus", "arm.second_moment")


def _pressure(bar: float) -> list[float]:
    return [0.0, bar * 1e5, bar * 1e5]  # chambers 2 and 3, Pa gauge


def paper_in_frame(xz_mm: tuple[float, float], length: float) -> list[float]:
    """A printed (x, z) in mm, mapped to this package's frame (module docstring)."""
    return [-xz_mm[0], 1e3 * length + xz_mm[1]]


def notes(length: float) -> list[str]:
    """The mapping and what is ambiguous, as printed in the output."""
    return [
        "frame: base at the origin, the unactuated arm along +z, gravity +z (the arm hangs); chambers 2 and 3 at "
        "+x/2, so pressurising them bends the arm towards -x: x_here = -x_paper",
        f"z: the paper prints 13 and 16 mm, not the tip's distance from the base (L0 = {1e3 * length:g} mm); read "
        "here as the axial displacement from the unactuated straight arm, z_here = L0 + z_paper (an assumption: "
        "it may be measured from the rest pose under the tip mass, about 2 mm lower, or another reference)",
        "the paper's z is the same for its Cosserat, CC and experimental columns: probably not computed per model",
        "with Table 3's parameters the bending is about 5.8 mm at 0.4 bar where the paper prints 30 mm: Table 2 "
        "cannot be reproduced from Table 3 (docs/model.md, number 2); the calibration below closes the gap",
        "cosserat: the paper's model with gravity and the tip mass of the parameters; cc: pressures only",
    ]


def table2(params: Mapping[str, Any]) -> dict[str, Any]:
    """Rows of Table 2 (model and paper values, mm, this package's frame) and the notes."""
    L = settings(ArmParameters, params).length
    cos, cc = CosseratArm.from_config(params), ConstantCurvatureArm.from_config(params)
    rows = []
    for bar in PRESSURES_BAR:
        r_cos = cos.statics(_pressure(bar)).state.tip_position
        r_cc = cc.statics(_pressure(bar)).state.tip_position
        rows.append(
            {
                "pressure_bar": bar,
                "cosserat_mm": [1e3 * float(r_cos[0]), 1e3 * float(r_cos[2])],
                "cc_mm": [1e3 * float(r_cc[0]), 1e3 * float(r_cc[2])],
                "paper": {k: paper_in_frame(v, L) for k, v in PAPER[bar].items()},
            }
        )
    return {"rows": rows, "notes": notes(L)}


def calibrate_to_experiment(params: Mapping[str, Any], workers: int | None = 1) -> FitResult:
    """Fit FIT_KEYS to the paper's four experimental numbers (x and z at 0.4 and 0.6 bar)."""
    L = settings(ArmParameters, params).length
    meas = np.array(
        [
            [
                paper_in_frame(PAPER[b]["experiment_mm"], L)[0] * 1e-3,
                0.0,
                paper_in_frame(PAPER[b]["experiment_mm"], L)[1] * 1e-3,
            ]
            for b in PRESSURES_BAR
        ]
    )
    data = StaticData(
        "paper Table 2, experiment",
        np.array([_pressure(b) for b in PRESSURES_BAR]),
        np.zeros((len(PRESSURES_BAR), 3)),
        meas,
        axes=(0, 2),
    )
    keys = parse_keys(list(FIT_KEYS), params)
    return fit([data], keys, params, starts=3, workers=workers)
