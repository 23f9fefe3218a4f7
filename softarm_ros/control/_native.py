"""ctypes binding of the controller's C kernel (``_smc.c``): the laws, called by the Python faces.

:class:`Params` and :class:`IO` mirror ``smc_params_t`` and ``smc_io_t``; their sizes are checked
against the compiled library at import, so a field added on one side only fails loudly here. The
fields of :class:`IO` (all doubles) are also reachable as slices of one numpy array (:data:`IO_FIELD`),
which is how the controller fills its inputs and reads its outputs without a ctypes call per field.
"""

from __future__ import annotations

import ctypes
import importlib.util

import numpy as np

__all__ = ["IO", "IO_FIELD", "LIB", "TIP", "UPDATE", "UPDATE_STATE", "Params", "io_buffer", "ptr", "vec"]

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


def _load() -> ctypes.CDLL:
    spec = importlib.util.find_spec("softarm_ros.control._smc")
    if spec is None or not spec.origin:
        raise ImportError(
            "the compiled controller kernel softarm_ros/control/_smc*.so is missing: install the "
            "package with 'pip install .' (or 'make install'), which compiles it"
        )
    lib = ctypes.CDLL(spec.origin)
    vp, dp = ctypes.c_void_p, ctypes.POINTER(_D)
    lib.smc_update.argtypes = [vp, vp]
    lib.smc_update.restype = ctypes.c_int
    lib.smc_rotation_vector.argtypes = [dp, dp]
    lib.smc_rotation_vector.restype = None
    lib.smc_quaternion_to_matrix.argtypes = [dp, dp]
    lib.smc_quaternion_to_matrix.restype = None
    lib.smc_estimate.argtypes = [vp, dp, dp, dp, dp, dp, ctypes.c_int, dp, dp]
    lib.smc_estimate.restype = None
    lib.smc_allocate_equal.argtypes = [vp, _D, dp, dp, dp, dp]
    lib.smc_allocate_equal.restype = ctypes.c_int
    lib.smc_allocate_moment.argtypes = [vp, _D, dp, dp, dp, dp, dp, dp]
    lib.smc_allocate_moment.restype = ctypes.c_int
    lib.smc_matrices_to_quaternions.argtypes = [dp, ctypes.c_long, dp]
    lib.smc_matrices_to_quaternions.restype = None
    lib.smc_saturate.argtypes = [ctypes.c_int, _D, dp, dp, ctypes.c_long]
    lib.smc_saturate.restype = None
    sizes = (ctypes.c_long * 2)()
    lib.smc_sizes(sizes)
    if (sizes[0], sizes[1]) != (ctypes.sizeof(Params), ctypes.sizeof(IO)):
        raise ImportError(
            f"softarm_ros/control/_smc: structure sizes {tuple(sizes)} differ from the Python "
            f"mirror ({ctypes.sizeof(Params)}, {ctypes.sizeof(IO)}): reinstall the package"
        )
    return lib


LIB = _load()
# The per-period update, the per-step tip measurement and the two fused (the one-process runner's, from the
# state's node rows) through the extension module's METH_FASTCALL entries (a tenth of a ctypes call; _smc.c)
_EXT = importlib.import_module("softarm_ros.control._smc")
UPDATE, TIP, UPDATE_STATE = _EXT.update, _EXT.tip, _EXT.update_state


def ptr(x: np.ndarray) -> ctypes._Pointer:
    """A double pointer to a C-contiguous float64 array (the caller keeps the array alive)."""
    return x.ctypes.data_as(ctypes.POINTER(_D))


def vec(x: object, n: int = 3) -> np.ndarray:
    """A fresh C-contiguous float64 copy of x, flattened to n values."""
    return np.array(x, dtype=np.float64).reshape(n)
