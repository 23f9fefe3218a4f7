"""Calibration (no ROS): fit ``arm.*`` parameters to measured tip positions through the model.

``data`` (static CSV, time-series CSV, MCAP recordings), ``keys`` (``--fit`` items, bounds from config
SPECS), ``evaluate`` (one function maps parameter sets to model results: the seam for process pools and
Dask), ``fit`` (least squares, intervals, identifiability), ``report`` (fitted parameter file, figure).
For a real arm (docs/real-arm.md): ``register`` (the capture frame to the base, the marker offset),
``regulator`` (the regulators' time constant and dead time), ``mcap_inputs`` (their rows from MCAP).
"""

from .data import SeriesData, StaticData, load_data
from .evaluate import Evaluation, evaluate_many, make_executor, predict
from .fit import FitResult, ParameterFit, fit
from .keys import FitKey, apply_values, parse_keys
from .report import plot_fit, write_parameter_file

__all__ = [
    "Evaluation",
    "FitKey",
    "FitResult",
    "ParameterFit",
    "SeriesData",
    "StaticData",
    "apply_values",
    "evaluate_many",
    "fit",
    "load_data",
    "make_executor",
    "parse_keys",
    "plot_fit",
    "predict",
    "write_parameter_file",
]
