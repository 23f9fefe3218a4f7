"""``softarm table2 [--json] [--config FILE] [--set KEY=VALUE]``: the paper's Table 2, honestly.

The tip (x, z) of the Cosserat and constant-curvature models for 0.4 and 0.6 bar in chambers 2 and 3,
beside the paper's printed values (mapped to this package's frame, see the notes), the differences, and
a calibration of E and the second moment to the paper's experimental column
(:mod:`softarm_ros.calibrate.table2`).
"""

from __future__ import annotations

import argparse
import json

from ..calibrate.table2 import FIT_KEYS, calibrate_to_experiment, table2
from .common import add_config_arguments, parameters_from

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options."""
    add_config_arguments(parser)
    parser.add_argument("--no-calibration", action="store_true", help="only the table, no fit to the experiment")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _xz(v: list[float]) -> str:
    return f"({v[0]:8.2f}, {v[1]:7.2f})"


def run(args: argparse.Namespace) -> int:
    """Compute and print the table (and the calibration)."""
    params = parameters_from(args)
    out = table2(params)
    result = None if args.no_calibration else calibrate_to_experiment(params)
    if result is not None:
        s = result.summary()
        out["calibration"] = {
            "data": "the paper's experimental column: x and z at 0.4 and 0.6 bar (4 numbers)",
            "fit": list(FIT_KEYS),
            "parameters": s["parameters"],
            "correlations": s["correlations"],
            "fitted_mm": [[1e3 * float(r[0]), 1e3 * float(r[2])] for r in result.predicted_after],
            "residual_rms_before_m": s["residual_rms_before_m"],
            "residual_rms_after_m": s["residual_rms_after_m"],
            "residual_max_after_m": s["residual_max_after_m"],
            "identifiable": "four numbers at one bending direction identify two stiffness combinations: the "
            "bending compliance (chamber force x d / (E I), through x) and the axial one "
            "(chamber force / (E A), through z, given the z reading of the notes). E, I, A, d and "
            "the chamber area cannot be separated further; the viscosity, density and tip inertia "
            "not at all (static data); two numbers are left to check the fit",
            "warnings": s["warnings"],
        }
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print("Table 2: tip (x, z) in mm, this package's frame; chambers 2 and 3 at the pressure, chamber 1 at 0")
    print(f"  {'bar':>4}  {'Cosserat':>18}  {'CC':>18}  {'paper Cosserat':>18}  {'paper CC':>18}  {'experiment':>18}")
    for row in out["rows"]:
        p = row["paper"]
        print(
            f"  {row['pressure_bar']:4.1f}  {_xz(row['cosserat_mm'])}  {_xz(row['cc_mm'])}  "
            f"{_xz(p['cosserat_mm'])}  {_xz(p['cc_mm'])}  {_xz(p['experiment_mm'])}"
        )
    print("  differences (mm):")
    for row in out["rows"]:
        e = row["paper"]["experiment_mm"]
        d = [
            [a - b for a, b in zip(row[k], ref)]
            for k, ref in (
                ("cosserat_mm", e),
                ("cc_mm", e),
                ("cosserat_mm", row["paper"]["cosserat_mm"]),
                ("cc_mm", row["paper"]["cc_mm"]),
            )
        ]
        print(
            f"  {row['pressure_bar']:4.1f}  Cosserat - experiment {_xz(d[0])}, CC - experiment {_xz(d[1])}, "
            f"Cosserat - paper's {_xz(d[2])}, CC - paper's {_xz(d[3])}"
        )
    for n in out["notes"]:
        print(f"  note: {n}")
    if result is not None:
        c = out["calibration"]
        print("Calibrated to the experimental column (" + ", ".join(FIT_KEYS) + "):")
        print("  " + result.format().replace("\n", "\n  "))
        for bar, xz, row in zip((r["pressure_bar"] for r in out["rows"]), c["fitted_mm"], out["rows"]):
            e = row["paper"]["experiment_mm"]
            print(f"  {bar:4.1f} bar: fitted Cosserat {_xz(xz)} against the experiment {_xz(e)}")
        print(f"  identifiable: {c['identifiable']}")
    return 0
