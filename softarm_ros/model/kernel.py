"""ctypes binding of the C kernel (``_kernel.c``; the spatial ODE itself in ``_kernel_ode.h``): its integration,
the Newton solve and the common dynamic step.

Every structure shared with C has a mirror here (ctypes Structures, numpy structured dtypes for the
per-node rows) and is checked at load against the kernel's own ``sa_layout()`` table (sizes and field
offsets): a field added, removed or moved on one side only raises ImportError instead of being read
wrong. See docs/engine.md.
"""

from __future__ import annotations

import ctypes
import importlib.util

import numpy as np

__all__ = [
    "NH",
    "NODE_DTYPE",
    "NODE_FIELDS",
    "NS",
    "NY",
    "STAGE_DTYPE",
    "STAGE_FIELDS",
    "BdfStruct",
    "RodStruct",
    "MultiStruct",
    "SolveInfo",
    "Solver",
    "StepStruct",
    "StepWork",
    "TIP",
    "accept",
    "history",
    "integrate",
    "integrate_range",
    "min_stretch",
    "multiple",
    "solve",
]

NY, NS, NH = 24, 12, 12  # doubles: state per node; stage values (v, u, q, w) and history per evaluation
NG = 10  # n(0), m(0) of the last NG steps kept for the compiled step's warm start (orders 1 .. NG - 1)

# One row of Y (node_t): the state at a node. r, n, m base frame; R columns d1 d2 d3; q, w body frame.
NODE_DTYPE = np.dtype(
    [("r", "f8", 3), ("R", "f8", (3, 3)), ("n", "f8", 3), ("m", "f8", 3), ("q", "f8", 3), ("w", "f8", 3)]
)
# One row of S (stage_t): the values at an evaluation point; the history rows (y_h) have the same fields.
STAGE_DTYPE = np.dtype([("v", "f8", 3), ("u", "f8", 3), ("q", "f8", 3), ("w", "f8", 3)])


def _columns(dtype: np.dtype) -> dict[str, slice]:
    """The columns of each field of a row dtype in the plain (rows, doubles) arrays the kernel fills."""
    out = {}
    assert dtype.names is not None and dtype.fields is not None  # a structured dtype
    for name in dtype.names:
        sub, offset = dtype.fields[name][:2]
        out[name] = slice(offset // 8, offset // 8 + sub.itemsize // 8)
    return out


NODE_FIELDS = _columns(NODE_DTYPE)  # e.g. Y[:, NODE_FIELDS["r"]] is r at every node
STAGE_FIELDS = _columns(STAGE_DTYPE)

_D = ctypes.c_double
_DP = ctypes.POINTER(ctypes.c_double)


class RodStruct(ctypes.Structure):
    """Mirror of ``rod_t`` in _kernel.c (parameters and the current step's inputs)."""

    _fields_ = [
        ("N", ctypes.c_int),
        ("L", _D),
        ("rhoA", _D),
        ("rhoJ", _D * 3),
        ("Kl", _D * 3),
        ("Vl", _D * 3),
        ("Kt", _D * 3),
        ("Vt", _D * 3),
        ("G", _D * 3),
        ("F", _D * 3),
        ("p", _D * 9),
        ("mt", _D),
        ("Jt", _D * 3),
        ("Fdis", _D * 3),
        ("Mdis", _D * 3),
        ("dis_body", ctypes.c_int),
        ("c0", _D),
    ]


class SolveInfo(ctypes.Structure):
    """Mirror of ``solve_info_t``: how a solve went."""

    _fields_ = [
        ("iterations", ctypes.c_int),
        ("evaluations", ctypes.c_int),  # base-to-tip integrations
        ("jacobians", ctypes.c_int),
        ("stretch_row", ctypes.c_int),  # evaluation row of the smallest stretch v3
        ("overflows", ctypes.c_int),  # integrations that returned a non-finite number
        ("residual", _D),
        ("min_stretch", _D),
    ]


class BdfStruct(ctypes.Structure):
    """Mirror of ``bdf_t``: the BDF-alpha coefficients of eq. 28."""

    _fields_ = [("c0", _D), ("c1", _D), ("c2", _D), ("d1", _D)]


class StepStruct(ctypes.Structure):
    """Mirror of ``step_t``: the compiled step's buffers (owned by StepWork), settings and results."""

    _fields_ = [
        ("y1", _DP),
        ("y2", _DP),
        ("yd1", _DP),
        ("offset", _DP),
        ("hist", _DP),
        ("gh", _DP),
        ("rh", _DP),
        ("J", _DP),
        ("Y", _DP),
        ("S", _DP),
        ("coef", BdfStruct),
        ("tol", _D),
        ("maxit", ctypes.c_int),
        ("jac_ok", ctypes.c_int),
        ("order", ctypes.c_int),  # the next warm start's extrapolation order, 1 .. NG - 1
        ("varied", ctypes.c_int),  # set by the caller when the step's inputs changed; sa_step clears it
        ("area", _D),  # chamber area A_i: the compiled step writes F_i = P_i A_i from its pressures
        ("status", ctypes.c_int),
        ("info", SolveInfo),
    ]


class MultiStruct(ctypes.Structure):
    """Mirror of ``multi_t``: the compiled multiple shooting's buffers (owned by multishoot.py) and results."""

    _fields_ = [
        ("M", ctypes.c_int),
        ("n", ctypes.c_int),
        ("b", ctypes.POINTER(ctypes.c_int)),
        ("starts", _DP),
        ("ends", _DP),
        ("F", _DP),
        ("J", _DP),
        ("tmp", _DP),
        ("tol", _D),
        ("maxit", ctypes.c_int),
        ("jac_ok", ctypes.c_int),
        ("info", SolveInfo),
    ]


def _expected_layout() -> dict[str, int]:
    out = {"NY": NY, "NS": NS, "NH": NH, "NG": NG}
    for cname, struct in (
        ("rod_t", RodStruct),
        ("solve_info_t", SolveInfo),
        ("bdf_t", BdfStruct),
        ("step_t", StepStruct),
        ("multi_t", MultiStruct),
    ):
        out[cname] = ctypes.sizeof(struct)
        for name, *_ in struct._fields_:
            out[f"{cname}.{name}"] = getattr(struct, name).offset
    for cname, dtype in (("node_t", NODE_DTYPE), ("stage_t", STAGE_DTYPE)):
        out[cname] = dtype.itemsize
        assert dtype.names is not None and dtype.fields is not None
        for name in dtype.names:
            out[f"{cname}.{name}"] = dtype.fields[name][1]
    return out


def check_layout(lib: ctypes.CDLL) -> None:
    """Compare every shared structure's size and field offsets with the kernel's; raise ImportError on a mismatch."""
    names = (ctypes.c_char_p * 256)()
    values = (ctypes.c_long * 256)()
    n = lib.sa_layout(names, values, 256)
    kernel = {(names[i] or b"").decode(): int(values[i]) for i in range(min(n, 256))}
    expected = _expected_layout()
    wrong = [
        f"{k}: C {kernel.get(k)}, Python {expected.get(k)}"
        for k in sorted(set(kernel) | set(expected))
        if kernel.get(k) != expected.get(k)
    ]
    if wrong:
        raise ImportError(
            "the compiled rod kernel's structures do not match softarm_ros/model/kernel.py ("
            + "; ".join(wrong)
            + "): reinstall the package ('make install') or fix the mirror"
        )


def _load() -> ctypes.CDLL:
    spec = importlib.util.find_spec("softarm_ros.model._kernel")
    if spec is None or not spec.origin:
        raise ImportError(
            "the compiled rod kernel softarm_ros/model/_kernel*.so is missing: install the package "
            "with 'pip install .' (or 'make install'), which compiles it"
        )
    lib = ctypes.CDLL(spec.origin)
    dp = _DP
    ip = ctypes.POINTER(ctypes.c_int)
    rp = ctypes.POINTER(RodStruct)
    lib.sa_layout.argtypes = [ctypes.POINTER(ctypes.c_char_p), ctypes.POINTER(ctypes.c_long), ctypes.c_int]
    lib.sa_layout.restype = ctypes.c_int
    check_layout(lib)
    lib.sa_integrate.argtypes = [rp, dp, dp, dp, dp, dp]
    lib.sa_integrate.restype = ctypes.c_int
    lib.sa_solve.argtypes = [rp, dp, dp, dp, ip, _D, ctypes.c_int, dp, dp, ctypes.POINTER(SolveInfo)]
    lib.sa_solve.restype = ctypes.c_int
    lib.sa_integrate_range.argtypes = [rp, dp, dp, ctypes.c_int, ctypes.c_int, dp, dp, dp, dp]
    lib.sa_integrate_range.restype = ctypes.c_int
    lib.sa_history.argtypes = [ctypes.c_int, ctypes.POINTER(BdfStruct), dp, dp, dp, dp, dp]
    lib.sa_history.restype = None
    lib.sa_accept.argtypes = [ctypes.c_int, _D, dp, dp, dp, dp, dp, dp]
    lib.sa_accept.restype = None
    lib.sa_min_stretch.argtypes = [ctypes.c_int, dp, ip]
    lib.sa_min_stretch.restype = _D
    lib.sa_multiple.argtypes = [rp, dp, dp, dp, ctypes.POINTER(MultiStruct), dp, dp]
    lib.sa_multiple.restype = ctypes.c_int
    return lib


_LIB = _load()
# The common step and the tip measurement through the extension module's METH_FASTCALL entries (a tenth of a
# ctypes call's cost; _kernel.c)
_EXT = importlib.import_module("softarm_ros.model._kernel")
_STEP = _EXT.step
#: tip(Y, out): the tip's quaternion, velocity and angular velocity of node rows Y into 10 float64 (arm/rotations.h)
TIP = _EXT.tip


def _ptr(a: np.ndarray | None) -> ctypes._Pointer | None:
    return None if a is None else a.ctypes.data_as(_DP)


def integrate(
    rod: RodStruct, hist: np.ndarray, g: np.ndarray, Y: np.ndarray | None = None, S: np.ndarray | None = None
) -> tuple[np.ndarray, bool]:
    """Integrate base to tip from g = (n(0), m(0)); return (tip residual, finite)."""
    res = np.empty(6)
    bad = _LIB.sa_integrate(ctypes.byref(rod), _ptr(hist), _ptr(g), _ptr(Y), _ptr(S), _ptr(res))
    return res, bad == 0


def integrate_range(
    rod: RodStruct,
    hist: np.ndarray,
    y0: np.ndarray,
    k0: int,
    k1: int,
    Y: np.ndarray | None = None,
    S: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, bool]:
    """One multiple-shooting segment: from the 24-double state y0 at node k0 to node k1.

    Returns (state at k1, tip residual (meaningful when k1 == N), finite).
    """
    yend = np.empty(NY)
    res = np.zeros(6)
    bad = _LIB.sa_integrate_range(
        ctypes.byref(rod),
        _ptr(hist),
        _ptr(np.ascontiguousarray(y0, dtype=float)),
        int(k0),
        int(k1),
        _ptr(Y),
        _ptr(S),
        _ptr(yend),
        _ptr(res),
    )
    return yend, res, bad == 0


def history(
    coef: BdfStruct, y1: np.ndarray, y2: np.ndarray, yd1: np.ndarray, offset: np.ndarray, out: np.ndarray | None = None
) -> np.ndarray:
    """The eq. 28 history y_h at all 2N + 1 evaluation points (``sa_history``; rod.py explains the rows)."""
    N = len(y1) - 1
    out = np.empty((2 * N + 1, NH)) if out is None else out
    _LIB.sa_history(N, ctypes.byref(coef), _ptr(y1), _ptr(y2), _ptr(yd1), _ptr(offset), _ptr(out))
    return out


def accept(
    c0: float, S: np.ndarray, hist: np.ndarray, y1: np.ndarray, y2: np.ndarray, yd1: np.ndarray, offset: np.ndarray
) -> None:
    """Shift the eq. 28 history in place after a converged solve (``sa_accept``)."""
    _LIB.sa_accept(len(y1) - 1, float(c0), _ptr(S), _ptr(hist), _ptr(y1), _ptr(y2), _ptr(yd1), _ptr(offset))


def min_stretch(S: np.ndarray) -> tuple[float, int]:
    """The smallest stretch v3 over the evaluation points of S and its row (``sa_min_stretch``)."""
    row = ctypes.c_int(0)
    value = _LIB.sa_min_stretch((len(S) - 1) // 2, _ptr(S), ctypes.byref(row))
    return float(value), int(row.value)


class Solver:
    """Holds the reusable Jacobian between solves (the warm start of the Newton iteration).

    ``J`` and the validity flag may live in a StepWork, so that the compiled step and the Python paths
    share one Jacobian.
    """

    def __init__(self, J: np.ndarray | None = None, jac_ok: ctypes._Pointer | None = None) -> None:
        self.J = np.zeros((6, 6)) if J is None else J
        self._jac_ok = ctypes.pointer(ctypes.c_int(0)) if jac_ok is None else jac_ok
        self.info = SolveInfo()

    def invalidate(self) -> None:
        """Force a fresh finite-difference Jacobian at the next solve."""
        self._jac_ok[0] = 0

    def solve(
        self, rod: RodStruct, hist: np.ndarray, g: np.ndarray, tol: float, maxit: int, Y: np.ndarray, S: np.ndarray
    ) -> int:
        """Run the Newton shooting solve in place on g; return the kernel's status (0 = converged, 4 = stretch <= 0)."""
        return _LIB.sa_solve(
            ctypes.byref(rod),
            _ptr(hist),
            _ptr(g),
            _ptr(self.J),
            self._jac_ok,
            float(tol),
            int(maxit),
            _ptr(Y),
            _ptr(S),
            ctypes.byref(self.info),
        )


class StepWork:
    """The buffers of the compiled step (``sa_step``), allocated once per arm, and the step's settings.

    The eq. 28 history (y1, y2, yd1, offset), n(0), m(0) of the last NG steps (gh, newest first; g and g_prev are
    views of its first two rows), the reused
    Jacobian, the work history and the results Y (NODE_DTYPE rows) and S (STAGE_DTYPE rows).
    """

    def __init__(self, n_nodes: int) -> None:
        N = n_nodes
        self.y1 = np.zeros((N + 1, NS))
        self.y2 = np.zeros((N + 1, NS))
        self.yd1 = np.zeros((N + 1, NS))
        self.offset = np.zeros((N, NS))
        self.hist = np.zeros((2 * N + 1, NH))
        self.gh = np.zeros((NG, 6))
        self.rh = np.zeros(NG)  # the final residual norms of the solutions in gh
        self.g, self.g_prev = self.gh[0], self.gh[1]
        self.J = np.zeros((6, 6))
        self.Y = np.zeros((N + 1, NY))
        self.S = np.zeros((2 * N + 1, NS))
        self.struct = StepStruct()
        for name in ("y1", "y2", "yd1", "offset", "hist", "gh", "rh", "J", "Y", "S"):
            setattr(self.struct, name, _ptr(getattr(self, name)))
        self.info = self.struct.info
        jac_ok = ctypes.cast(ctypes.addressof(self.struct) + StepStruct.jac_ok.offset, ctypes.POINTER(ctypes.c_int))
        self.solver = Solver(self.J, jac_ok)
        self._ref = ctypes.byref(self.struct)
        self.address = ctypes.addressof(self.struct)

    def set_coefficients(self, c0: float, c1: float, c2: float, d1: float, tol: float, maxit: int) -> None:
        """The BDF-alpha coefficients, tolerance and iteration limit of the compiled step."""
        coef = self.struct.coef
        coef.c0, coef.c1, coef.c2, coef.d1 = c0, c1, c2, d1
        self.struct.tol = tol
        self.struct.maxit = maxit

    def push_guess(self, g: np.ndarray, residual: float) -> None:
        """Shift n(0), m(0) after a step the rare paths took (gh[i + 1] <- gh[i], gh[0] <- ``g``, solved to the
        residual norm ``residual``), and the next warm start linear (the compiled step picks its order from its own
        steps)."""
        self.gh[1:] = self.gh[:-1].copy()
        self.gh[0] = g
        self.rh[1:] = self.rh[:-1].copy()
        self.rh[0] = residual
        self.struct.order = 1

    def step(self, rod_address: int, pressures: tuple[float, float, float]) -> int:
        """One compiled step (``sa_step``) on this work for the rod at ``rod_address`` (``ctypes.addressof`` of a
        RodStruct its caller keeps alive) with the chamber ``pressures`` (Pa, floats: F_i = P_i A_i written into
        the rod; ValueError unless 3 finite floats); the status (0: taken, history shifted)."""
        return _STEP(rod_address, self.address, pressures)


def multiple(
    rod: RodStruct, hist: np.ndarray, g: np.ndarray, guess: np.ndarray, work: MultiStruct, Y: np.ndarray, S: np.ndarray
) -> int:
    """One multiple-shooting solve (``sa_multiple``) on the buffers of ``work``; g in place; the status."""
    return _LIB.sa_multiple(
        ctypes.byref(rod),
        _ptr(hist),
        _ptr(g),
        _ptr(np.ascontiguousarray(guess, dtype=float)),
        ctypes.byref(work),
        _ptr(Y),
        _ptr(S),
    )


def solve(
    rod: RodStruct, hist: np.ndarray, g: np.ndarray, tol: float, maxit: int, Y: np.ndarray, S: np.ndarray
) -> tuple[int, SolveInfo]:
    """One-shot solve with a fresh Jacobian; return (status, info)."""
    s = Solver()
    status = s.solve(rod, hist, g, tol, maxit, Y, S)
    return status, s.info
