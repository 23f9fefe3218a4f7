"""The controller's C kernel (``_smc.c``, one extension module): its entries and the mirrors of its structures.

:class:`Params` and :class:`IO` mirror ``smc_params_t`` and ``smc_io_t`` (ctypes structures: the memory the
kernel reads and writes, passed by address); their sizes are checked against the compiled module at import,
so a field added on one side only fails loudly here. The fields of :class:`IO` (all doubles) are also
reachable as slices of one numpy array (:data:`IO_FIELD`), which is how the controller fills its inputs and
reads its outputs without a call per field. The kernel's functions are the module's METH_FASTCALL entries,
the same .so loaded once.
"""

from __future__ import annotations

import ctypes
import importlib
import importlib.util
from types import ModuleType

import numpy as np

__all__ = [
    "ALLOCATE_EQUAL",
    "ALLOCATE_MOMENT",
    "ESTIMATE",
    "IO",
    "IO_FIELD",
    "SATURATE",
    "TIP",
    "UPDATE",
    "UPDATE_STATE",
    "Params",
    "address",
    "io_buffer",
    "vec",
]

_D = ctypes.c_double
_D3 = _D * 3


class Params(ctypes.Structure):
    """Mirror of ``smc_params_t``: gains, limits, chamber map and estimator constants (set once)."""

    _fields_ = [
        ("c1", _D),
        ("c2", _D),
        ("c3", _D),
        ("k1", _D),
        ("k2", _D),
        ("phi", _D),
        ("period", _D),
        ("p_min", _D),
        ("p_max", _D),
        ("slew_rate", _D),
        ("kp_theta", _D),
        ("kd_theta", _D),
        ("tip_mass", _D),
        ("tip_inertia", _D3),
        ("gravity", _D3),
        ("areas", _D3),
        ("area_sum", _D),
        ("B", _D * 9),
        ("B_inv", _D * 9),
        ("L0", _D),
        ("EA", _D),
        ("VA", _D),
        ("rhoA", _D),
        ("K_theta", _D3),
        ("V_theta", _D3),
        ("sat_clip", ctypes.c_int),
        ("orientation_hold", ctypes.c_int),
        ("tip_axis", ctypes.c_int),
        ("estimate", ctypes.c_int),
        ("has_moment", ctypes.c_int),
        ("pad_", ctypes.c_int),
    ]


class IO(ctypes.Structure):
    """Mirror of ``smc_io_t``: one update's inputs, the controller's state and the outputs."""

    _fields_ = [
        ("t", _D),
        ("use_quaternion", _D),
        ("r", _D3),
        ("q", _D * 4),
        ("R", _D * 9),
        ("v", _D3),
        ("w", _D3),
        ("n", _D3),
        ("m", _D3),
        ("r_des", _D3),
        ("v_des", _D3),
        ("a_des", _D3),
        ("known_force", _D3),
        ("known_moment", _D3),
        ("integral", _D3),
        ("has_t_last", _D),
        ("t_last", _D),
        ("prev", _D3),
        ("pressure", _D3),
        ("e1", _D3),
        ("e2", _D3),
        ("sigma", _D3),
        ("integral_out", _D3),
        ("accel", _D3),
        ("force", _D3),
        ("fz_cmd", _D),
        ("fz", _D),
        ("moment_cmd", _D * 2),
        ("moment_fraction", _D),
        ("saturated", _D),
    ]


def _field_slices() -> dict[str, slice]:
    out = {}
    for name, ctype, *_ in IO._fields_:
        start = getattr(IO, name).offset // 8
        out[name] = slice(start, start + ctypes.sizeof(ctype) // 8)
    return out


#: field name -> slice of the IO structure seen as float64 values
IO_FIELD = _field_slices()


def io_buffer(io: IO) -> np.ndarray:
    """The IO structure as a float64 array sharing its memory."""
    return np.frombuffer(memoryview(io).cast("B"), dtype=np.float64)


def _load() -> ModuleType:
    if importlib.util.find_spec("softarm_ros.control._smc") is None:
        raise ImportError(
            "the compiled controller kernel softarm_ros/control/_smc*.so is missing: install the "
            "package with 'pip install .' (or 'make install'), which compiles it"
        )
    ext = importlib.import_module("softarm_ros.control._smc")
    sizes = ext.sizes()
    if tuple(sizes) != (ctypes.sizeof(Params), ctypes.sizeof(IO)):
        raise ImportError(
            f"softarm_ros/control/_smc: structure sizes {tuple(sizes)} differ from the Python "
            f"mirror ({ctypes.sizeof(Params)}, {ctypes.sizeof(IO)}): reinstall the package"
        )
    return ext


_EXT = _load()
# The per-period update, the per-step tip measurement and the two fused (the one-process runner's, from the
# state's node rows); the estimate, the allocations and the saturation (the Python faces' direct calls)
UPDATE, TIP, UPDATE_STATE = _EXT.update, _EXT.tip, _EXT.update_state
ESTIMATE, ALLOCATE_EQUAL, ALLOCATE_MOMENT, SATURATE = (
    _EXT.estimate,
    _EXT.allocate_equal,
    _EXT.allocate_moment,
    _EXT.saturate,
)


def address(structure: ctypes.Structure) -> int:
    """The address of a kernel structure (the caller keeps it alive while the kernel uses it)."""
    return ctypes.addressof(structure)


def vec(x: object, n: int = 3) -> np.ndarray:
    """A fresh C-contiguous float64 copy of x, flattened to n values."""
    return np.array(x, dtype=np.float64).reshape(n)
