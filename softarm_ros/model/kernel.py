"""ctypes binding of the C kernel (``_kernel.c``): the spatial ODE, its integration and the Newton solve."""

from __future__ import annotations

import ctypes
import importlib.util

import numpy as np

__all__ = ["NH", "NS", "NY", "RodStruct", "Solver", "integrate", "integrate_range", "solve"]

NY, NS, NH = 24, 12, 12  # doubles: state per node; stage values (v, u, q, w) and history per evaluation


class RodStruct(ctypes.Structure):
    """Mirror of ``rod_t`` in _kernel.c (parameters and the current step's inputs)."""

    _fields_ = [
        ("N", ctypes.c_int),
        ("L", ctypes.c_double),
        ("rhoA", ctypes.c_double),
        ("rhoJ", ctypes.c_double * 3),
        ("Kl", ctypes.c_double * 3),
        ("Vl", ctypes.c_double * 3),
        ("Kt", ctypes.c_double * 3),
        ("Vt", ctypes.c_double * 3),
        ("G", ctypes.c_double * 3),
        ("F", ctypes.c_double * 3),
        ("p", ctypes.c_double * 9),
        ("mt", ctypes.c_double),
        ("Jt", ctypes.c_double * 3),
        ("Fdis", ctypes.c_double * 3),
        ("Mdis", ctypes.c_double * 3),
        ("dis_body", ctypes.c_int),
        ("c0", ctypes.c_double),
    ]


def _load() -> ctypes.CDLL:
    spec = importlib.util.find_spec("softarm_ros.model._kernel")
    if spec is None or not spec.origin:
        raise ImportError(
            "the compiled rod kernel softarm_ros/model/_kernel*.so is missing: install the package "
            "with 'pip install .' (or 'make install'), which compiles it"
        )
    lib = ctypes.CDLL(spec.origin)
    dp = ctypes.POINTER(ctypes.c_double)
    ip = ctypes.POINTER(ctypes.c_int)
    rp = ctypes.POINTER(RodStruct)
    lib.sa_integrate.argtypes = [rp, dp, dp, dp, dp, dp]
    lib.sa_integrate.restype = ctypes.c_int
    lib.sa_solve.argtypes = [rp, dp, dp, dp, ip, ctypes.c_double, ctypes.c_int, dp, dp, dp]
    lib.sa_solve.restype = ctypes.c_int
    lib.sa_integrate_range.argtypes = [rp, dp, dp, ctypes.c_int, ctypes.c_int, dp, dp, dp, dp]
    lib.sa_integrate_range.restype = ctypes.c_int
    return lib


_LIB = _load()
_DP = ctypes.POINTER(ctypes.c_double)


def _ptr(a: np.ndarray | None) -> ctypes._Pointer | None:  # type: ignore[name-defined]
    return None if a is None else a.ctypes.data_as(_DP)


def integrate(rod: RodStruct, hist: np.ndarray, g: np.ndarray, Y: np.ndarray | None = None,
              S: np.ndarray | None = None) -> tuple[np.ndarray, bool]:
    """Integrate base to tip from g = (n(0), m(0)); return (tip residual, finite)."""
    res = np.empty(6)
    bad = _LIB.sa_integrate(ctypes.byref(rod), _ptr(hist), _ptr(g), _ptr(Y), _ptr(S), _ptr(res))
    return res, bad == 0


def integrate_range(rod: RodStruct, hist: np.ndarray, y0: np.ndarray, k0: int, k1: int,
                    Y: np.ndarray | None = None, S: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, bool]:
    """One multiple-shooting segment: from the 24-double state y0 at node k0 to node k1.

    Returns (state at k1, tip residual (meaningful when k1 == N), finite).
    """
    yend = np.empty(NY)
    res = np.zeros(6)
    bad = _LIB.sa_integrate_range(ctypes.byref(rod), _ptr(hist), _ptr(np.ascontiguousarray(y0, dtype=float)),
                                  int(k0), int(k1), _ptr(Y), _ptr(S), _ptr(yend), _ptr(res))
    return yend, res, bad == 0


class Solver:
    """Holds the reusable Jacobian between solves (the warm start of the Newton iteration)."""

    def __init__(self) -> None:
        self.J = np.zeros((6, 6))
        self._jac_ok = ctypes.c_int(0)
        self.info = np.zeros(4)

    def invalidate(self) -> None:
        """Force a fresh finite-difference Jacobian at the next solve."""
        self._jac_ok.value = 0

    def solve(self, rod: RodStruct, hist: np.ndarray, g: np.ndarray, tol: float, maxit: int,
              Y: np.ndarray, S: np.ndarray) -> int:
        """Run the Newton shooting solve in place on g; return the kernel's status (0 = converged)."""
        return _LIB.sa_solve(ctypes.byref(rod), _ptr(hist), _ptr(g), _ptr(self.J), ctypes.byref(self._jac_ok),
                             float(tol), int(maxit), _ptr(Y), _ptr(S), _ptr(self.info))


def solve(rod: RodStruct, hist: np.ndarray, g: np.ndarray, tol: float, maxit: int, Y: np.ndarray,
          S: np.ndarray) -> tuple[int, np.ndarray]:
    """One-shot solve with a fresh Jacobian; return (status, info)."""
    s = Solver()
    status = s.solve(rod, hist, g, tol, maxit, Y, S)
    return status, s.info.copy()
