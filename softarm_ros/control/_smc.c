/*
 * The controller's laws in C: one update of the PID sliding-mode tip controller (docs/model.md,
 * "The control law"; the paper's eq. 18-27), the pressure allocation (eq. 5, 10, 27) and the
 * Kelvin-Voigt estimate of the tip wrench (eq. 11-12). The rotations and the tip measurement (quaternion and
 * base-frame twist of the rod's tip node, which every loop feeds the controller) are arm/rotations.h's, shared
 * with the model. One extension module, called through METH_FASTCALL entries (the table at the end) from
 * softarm_ros/control/_native.py; smc.py, allocation.py and estimator.py are the Python faces (settings,
 * schedule, hold on failure, result objects).
 *
 * Rounding. Compiled with -ffp-contract=off, so every product and sum rounds as written, like numpy's
 * element-wise operations. The dot products and 3x3 matrix-vector products (rotations.h: arm_dot3,
 * arm_mat_vec, arm_mat_t_vec) are written with fma() in the order numpy's OpenBLAS kernels use on x86-64,
 * so the controller's output is the same to the last bit as the numpy code it replaced
 * (docs/closed-loop-speed.md).
 *
 * Layouts: smc_params_t, smc_io_t (inputs, the controller's state and the outputs, all doubles) are
 * mirrored by ctypes structures in _native.py, checked at load against sizes().
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stddef.h>
#include <string.h>

#include "../arm/rotations.h" /* the rotations and the tip measurement, shared with the model */

typedef struct {
    double c1, c2, c3;          /* sliding surface, eq. 19 */
    double k1, k2, phi;         /* reaching law, eq. 23; boundary layer of eq. 21 */
    double period;              /* 1 / controller.rate, s */
    double p_min, p_max;        /* Pa */
    double slew_rate;           /* Pa/s */
    double kp_theta, kd_theta;  /* orientation hold */
    double tip_mass;            /* m_t */
    double tip_inertia[3];      /* J_t (diagonal) */
    double gravity[3];          /* G, base frame */
    double areas[3];            /* A_i */
    double area_sum;            /* sum A_i (numpy's sum, computed once in Python) */
    double B[9];                /* chamber map (F_z, M_x, M_y) = B P, row-major */
    double B_inv[9];
    double L0, EA, VA, rhoA;    /* estimator: eq. 12's axial stiffness and damping, rho A */
    double K_theta[3], V_theta[3];
    int sat_clip;               /* 0: eq. 21 as printed, 1: clip(sigma / phi, -1, 1) */
    int orientation_hold;       /* 0: equal pressures (eq. 27), 1: F_z and (M_x, M_y) */
    int tip_axis;               /* 0: F_z = F_p,z / (R e3)_z ("base_z"), 1: (R^T F_p)_z */
    int estimate;               /* n_L, m_L from the estimator instead of the measurement */
    int has_moment;             /* B is invertible */
    int pad_;
} smc_params_t;

typedef struct {
    /* inputs of one update */
    double t;
    double use_quaternion;            /* nonzero: R is built from q (the tip pose message's form) */
    double r[3], q[4], R[9], v[3], w[3]; /* tip pose and twist, base frame (q = [x, y, z, w], R row-major) */
    double n[3], m[3];                /* measured n_L, m_L (unused with estimate) */
    double r_des[3], v_des[3], a_des[3];
    double known_force[3], known_moment[3];
    /* the controller's state (read, and written on success) */
    double integral[3];
    double has_t_last, t_last;
    double prev[3];                   /* the last command */
    /* outputs */
    double pressure[3], e1[3], e2[3], sigma[3], integral_out[3], accel[3], force[3];
    double fz_cmd, fz, moment_cmd[2], moment_fraction, saturated;
} smc_io_t;

/* the update entries copy the inputs r ... a_des as one block of 37 doubles (run_update) */
typedef char inputs_are_contiguous[offsetof(smc_io_t, known_force) - offsetof(smc_io_t, r) == 37 * sizeof(double) ? 1 : -1];

static double clip(double x, double lo, double hi) { /* np.clip: NaN propagates, ties return the bound */
    double y = isnan(x) ? x : (x > lo ? x : lo);
    return isnan(y) ? y : (y < hi ? y : hi);
}

/* Quasi-static Kelvin-Voigt estimate of n_L, m_L (base frame): see estimator.py. */
static void smc_estimate(const smc_params_t *P, const double *r, const double *R, const double *v, const double *w,
                         const double *acceleration, int has_acceleration, double *n_L, double *m_L) {
    double axis[3] = {R[2], R[5], R[8]};
    double chord = sqrt(arm_dot3(r, r));
    double tilt = acos(arm_py_max(-1.0, arm_py_min(1.0, axis[2])));
    double half = 0.5 * tilt;
    double arc_factor = half < 1e-8 ? 1.0 : half / sin(half);
    double arc = chord * arc_factor;
    double chord_dir[3] = {0.0, 0.0, 1.0};
    if (chord > 0.0)
        for (int i = 0; i < 3; i++) chord_dir[i] = r[i] / chord;
    double arc_rate = arm_dot3(chord_dir, v) * arc_factor;
    double acc = has_acceleration ? arm_dot3(axis, acceleration) : 0.0;
    double g_axial = arm_dot3(P->gravity, chord_dir);
    double N = (P->EA * (arc - P->L0) + P->VA * arc_rate) / P->L0 - 0.5 * P->rhoA * P->L0 * g_axial
               + P->rhoA * P->L0 * acc / 3.0;
    double u[3], u_rate[3], mb[3];
    for (int i = 0; i < 3; i++) n_L[i] = N * axis[i];
    arm_rotation_vector(R, u);
    arm_mat_t_vec(R, w, u_rate);
    for (int i = 0; i < 3; i++) {
        u[i] = u[i] / P->L0;
        u_rate[i] = u_rate[i] / P->L0;
        mb[i] = P->K_theta[i] * u[i] + P->V_theta[i] * u_rate[i];
    }
    arm_mat_vec(R, mb, m_L);
}

/* Pressures as equal as the box allows with sum A_i P_i = fz; returns whether fz is met. */
static int fill(const smc_params_t *P, double fz, const double *lo, const double *hi, double *p) {
    const double *a = P->areas;
    double c = fz / P->area_sum;
    if (lo[0] <= c && c <= hi[0] && lo[1] <= c && c <= hi[1] && lo[2] <= c && c <= hi[2]) {
        p[0] = p[1] = p[2] = c; /* the usual case: equal pressures fit */
        return 1;
    }
    double f_lo = arm_dot3(a, lo), f_hi = arm_dot3(a, hi), tol = 1e-9 * arm_py_max(1.0, fabs(fz));
    if (fz <= f_lo) {
        for (int i = 0; i < 3; i++) p[i] = lo[i];
        return fz >= f_lo - tol;
    }
    if (fz >= f_hi) {
        for (int i = 0; i < 3; i++) p[i] = hi[i];
        return fz <= f_hi + tol;
    }
    /* g(c) = sum A_i clip(c, lo_i, hi_i) is piecewise linear and nondecreasing: find its segment. */
    double knots[6], g[6], x[3];
    int nk = 0;
    for (int i = 0; i < 6; i++) { /* sorted unique lo and hi (insertion) */
        double k = i < 3 ? lo[i] : hi[i - 3];
        int j = 0, dup = 0;
        while (j < nk && knots[j] <= k) dup |= knots[j++] == k;
        if (dup) continue;
        for (int l = nk; l > j; l--) knots[l] = knots[l - 1];
        knots[j] = k;
        nk++;
    }
    for (int j = 0; j < nk; j++) {
        for (int i = 0; i < 3; i++) x[i] = clip(knots[j], lo[i], hi[i]);
        g[j] = arm_dot3(a, x);
    }
    int j = 0;
    while (j < nk && g[j] < fz) j++; /* numpy searchsorted, side left */
    j = j < 1 ? 1 : j;
    j = j > nk - 1 ? nk - 1 : j;
    double c0 = knots[j - 1], c1 = knots[j], g0 = g[j - 1], g1 = g[j];
    c = g1 == g0 ? c1 : c0 + (fz - g0) * (c1 - c0) / (g1 - g0);
    for (int i = 0; i < 3; i++) p[i] = clip(c, lo[i], hi[i]);
    return 1;
}

/* Equal pressures (eq. 27) clipped into the box. Writes p, the produced wrench w = B p; returns fz met. */
static int smc_allocate_equal(const smc_params_t *P, double fz, const double *lo, const double *hi, double *p, double *w) {
    int met = fill(P, fz, lo, hi, p);
    arm_mat_vec(P->B, p, w);
    return met;
}

/* F_z first, then the largest share s in [0, 1] of the way to the commanded moment that fits the box. */
static int smc_allocate_moment(const smc_params_t *P, double fz, const double *mxy, const double *lo, const double *hi,
                               double *p, double *w, double *fraction) {
    double p_f[3], w_f[3];
    int met = fill(P, fz, lo, hi, p_f);
    int any = mxy[0] != 0.0 || mxy[1] != 0.0;
    arm_mat_vec(P->B, p_f, w_f);
    if (!P->has_moment || !any) {
        for (int i = 0; i < 3; i++) p[i] = p_f[i], w[i] = w_f[i];
        *fraction = any ? 0.0 : 1.0;
        return met;
    }
    /* from the force-only pressures towards the commanded moment, with zero net force */
    double dm[3] = {0.0, mxy[0] - w_f[1], mxy[1] - w_f[2]}, p_m[3], s = 1.0;
    arm_mat_vec(P->B_inv, dm, p_m);
    for (int i = 0; i < 3; i++) {
        if (p_m[i] > 0.0) s = arm_py_min(s, (hi[i] - p_f[i]) / p_m[i]);
        else if (p_m[i] < 0.0) s = arm_py_min(s, (lo[i] - p_f[i]) / p_m[i]);
    }
    s = arm_py_max(0.0, s);
    for (int i = 0; i < 3; i++) p[i] = clip(p_f[i] + s * p_m[i], lo[i], hi[i]); /* the clip removes round-off */
    arm_mat_vec(P->B, p, w);
    *fraction = s;
    return met;
}

/* eq. 21 as printed (sigma itself inside |sigma| < phi, sgn beyond), or clip(sigma / phi, -1, 1) */
static double sat_value(int sat_clip, double phi, double x) {
    if (sat_clip) return clip(x / phi, -1.0, 1.0);
    if (fabs(x) < phi) return x;
    return x > 0.0 ? 1.0 : (x < 0.0 ? -1.0 : x);
}

static void smc_saturate(int sat_clip, double phi, const double *x, double *out, long n) {
    for (long i = 0; i < n; i++) out[i] = sat_value(sat_clip, phi, x[i]);
}

static int finite3(const double *x) { return isfinite(x[0] + x[1] + x[2]); }

/*
 * One controller update at io->t (docs/model.md, "The control law"):
 *   e1 = r - r_des, e2 = v - v_des (eq. 18), sigma = c1 e1 + c2 e2 + c3 int e1 (eq. 19),
 *   a = a_des + (-k1 sigma - k2 sat(sigma) - c1 e2 - c3 e1) / c2 (eq. 20, 23, 25),
 *   F_p = n_L - m_t G - F_known + m_t a (eq. 20, 26), F_z from F_p, P from F_z (eq. 27).
 * Returns 0 with the outputs written and the state advanced, 1 when a value is not finite (nothing
 * written to the state: the caller holds the last command).
 */
static int smc_update(const smc_params_t *P, smc_io_t *io) {
    double n_L[3], m_L[3], e1[3], e2[3], integral[3], sigma[3], accel[3], F_p[3];
    const double *R = io->R;
    if (io->use_quaternion != 0.0) arm_quaternion_to_matrix(io->q, io->R);
    if (P->estimate) {
        smc_estimate(P, io->r, R, io->v, io->w, io->a_des, 1, n_L, m_L);
    } else {
        for (int i = 0; i < 3; i++) n_L[i] = io->n[i], m_L[i] = io->m[i];
    }
    /* Non-finite inputs propagate into F_p (every input enters it), checked once below. */
    double dt = io->has_t_last != 0.0 ? arm_py_max(0.0, io->t - io->t_last) : 0.0;
    for (int i = 0; i < 3; i++) {
        e1[i] = io->r[i] - io->r_des[i]; /* eq. 18 */
        e2[i] = io->v[i] - io->v_des[i];
        integral[i] = io->integral[i] + e1[i] * dt;
        sigma[i] = P->c1 * e1[i] + P->c2 * e2[i] + P->c3 * integral[i]; /* eq. 19 */
        accel[i] = io->a_des[i]
                   + (-P->k1 * sigma[i] - P->k2 * sat_value(P->sat_clip, P->phi, sigma[i]) - P->c1 * e2[i] - P->c3 * e1[i]) / P->c2;
        F_p[i] = n_L[i] - P->tip_mass * P->gravity[i] - io->known_force[i] + P->tip_mass * accel[i]; /* eq. 26 */
    }
    double fz_cmd;
    if (P->tip_axis) {
        double axis[3] = {R[2], R[5], R[8]};
        fz_cmd = arm_dot3(axis, F_p); /* (R^T F_p)_z */
    } else { /* the axial force whose z-component is F_p,z (tip height exact whatever the tilt) */
        fz_cmd = F_p[2] / arm_py_max(R[8], 0.2); /* 0.2 = cos(78 deg): below it the tilt is too large */
    }
    if (!(isfinite(fz_cmd) && finite3(sigma) && finite3(F_p))) return 1;

    /* the box this period: limits and slew */
    double step = P->slew_rate * (io->has_t_last != 0.0 ? arm_py_max(dt, 1e-12) : P->period), lo[3], hi[3];
    for (int i = 0; i < 3; i++) {
        double a = io->prev[i] - step, b = io->prev[i] + step;
        lo[i] = isnan(a) ? a : arm_py_max(P->p_min, a);
        hi[i] = isnan(b) ? b : arm_py_min(P->p_max, b);
    }
    double p[3], wr[3], m_xy[2] = {0.0, 0.0}, fraction = 1.0;
    int met;
    if (P->orientation_hold) {
        double w_b[3], theta[3], d[3], m_b[3], Jw[3], m_cmd[3];
        const double *J = P->tip_inertia;
        arm_mat_t_vec(R, io->w, w_b);
        arm_rotation_vector(R, theta); /* tilt of the tip from the base axis */
        for (int i = 0; i < 3; i++) d[i] = m_L[i] - io->known_moment[i], Jw[i] = J[i] * w_b[i];
        arm_mat_t_vec(R, d, m_b);
        double cr[3] = {w_b[1] * Jw[2] - w_b[2] * Jw[1], w_b[2] * Jw[0] - w_b[0] * Jw[2],
                        w_b[0] * Jw[1] - w_b[1] * Jw[0]};
        for (int i = 0; i < 3; i++)
            m_cmd[i] = J[i] * (-P->kp_theta * theta[i] - P->kd_theta * w_b[i]) + m_b[i] + cr[i];
        m_xy[0] = m_cmd[0], m_xy[1] = m_cmd[1];
        if (!isfinite(m_xy[0] + m_xy[1])) return 1;
        met = smc_allocate_moment(P, fz_cmd, m_xy, lo, hi, p, wr, &fraction);
    } else {
        met = smc_allocate_equal(P, fz_cmd, lo, hi, p, wr);
    }
    for (int i = 0; i < 3; i++) p[i] = clip(p[i], P->p_min, P->p_max);
    if (!finite3(p)) return 1;

    if (met) /* anti-windup: the integral only advances while the axial force is met */
        for (int i = 0; i < 3; i++) io->integral[i] = integral[i];
    io->has_t_last = 1.0;
    io->t_last = io->t;
    for (int i = 0; i < 3; i++) {
        io->pressure[i] = p[i], io->prev[i] = p[i];
        io->e1[i] = e1[i], io->e2[i] = e2[i], io->sigma[i] = sigma[i], io->integral_out[i] = io->integral[i];
        io->accel[i] = accel[i], io->force[i] = F_p[i];
    }
    io->fz_cmd = fz_cmd;
    io->fz = wr[0];
    io->moment_cmd[0] = m_xy[0], io->moment_cmd[1] = m_xy[1];
    io->moment_fraction = fraction;
    io->saturated = met ? 0.0 : 1.0;
    return 0;
}

/* sizeof of the shared structures, checked by _native.py at load */
static void smc_sizes(long *out) {
    out[0] = (long)sizeof(smc_params_t);
    out[1] = (long)sizeof(smc_io_t);
}

static PyObject *to_float64 = NULL; /* numpy.ascontiguousarray, imported for the first input not float64 already */

/* Copy n doubles from obj to dst: a C-contiguous float64 buffer as it is, anything else (a list, another
   dtype) through numpy.ascontiguousarray(obj, "float64"), the cast np.concatenate made. A vector must be
   1-D (np.concatenate's rule), a matrix (any_shape) any shape of n values (np.reshape's). -1: an error set. */
static int read_values(PyObject *obj, double *dst, Py_ssize_t n, int any_shape) {
    PyObject *converted = NULL;
    Py_buffer b;
    int got = PyObject_GetBuffer(obj, &b, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) == 0;
    if (got && !(b.itemsize == sizeof(double) && b.format != NULL && strcmp(b.format, "d") == 0)) {
        PyBuffer_Release(&b);
        got = 0;
    }
    if (!got) {
        PyErr_Clear();
        if (to_float64 == NULL) {
            PyObject *np = PyImport_ImportModule("numpy");
            if (np == NULL) return -1;
            to_float64 = PyObject_GetAttrString(np, "ascontiguousarray");
            Py_DECREF(np);
            if (to_float64 == NULL) return -1;
        }
        converted = PyObject_CallFunction(to_float64, "Os", obj, "float64");
        if (converted == NULL) return -1;
        if (PyObject_GetBuffer(converted, &b, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
            Py_DECREF(converted);
            return -1;
        }
    }
    int ok = b.len == n * (Py_ssize_t)sizeof(double) && (any_shape || b.ndim == 1);
    if (ok) memcpy(dst, b.buf, (size_t)n * sizeof(double));
    PyBuffer_Release(&b);
    Py_XDECREF(converted);
    if (!ok) PyErr_Format(PyExc_ValueError, "a controller input has the wrong shape (expected %zd values)", n);
    return ok ? 0 : -1;
}

/* The inputs of one update as one block of doubles: in[IN(field)] is smc_io_t's field (r ... a_des) */
#define IN(field) ((offsetof(smc_io_t, field) - offsetof(smc_io_t, r)) / sizeof(double))
enum { N_IN = IN(known_force) };

/* One call of an update entry: the structures, t and the inputs gathered before they are written to io */
typedef struct {
    const smc_params_t *P;
    smc_io_t *io;
    double t, in[N_IN];
} update_call_t;

/* The calls' shared shape check: nargs == expected, else usage as a TypeError (-1). */
static int arity(Py_ssize_t nargs, Py_ssize_t expected, const char *usage) {
    if (nargs == expected) return 0;
    PyErr_SetString(PyExc_TypeError, usage);
    return -1;
}

/* An update entry's arguments (nargs of them, usage the message if not): args[0], args[1] the addresses of an
   smc_params_t and an smc_io_t that the Python controller keeps alive, args[2] t; the inputs zeroed. -1: an
   error set. */
static int update_args(PyObject *const *args, Py_ssize_t nargs, Py_ssize_t expected, const char *usage,
                       update_call_t *c) {
    if (arity(nargs, expected, usage) < 0) return -1;
    c->P = (const smc_params_t *)PyLong_AsVoidPtr(args[0]);
    if (c->P == NULL && PyErr_Occurred()) return -1;
    c->io = (smc_io_t *)PyLong_AsVoidPtr(args[1]);
    if (c->io == NULL && PyErr_Occurred()) return -1;
    if (c->P == NULL || c->io == NULL) {
        PyErr_SetString(PyExc_ValueError, "update: null address");
        return -1;
    }
    c->t = PyFloat_AsDouble(args[2]);
    memset(c->in, 0, sizeof(c->in));
    return c->t == -1.0 && PyErr_Occurred() ? -1 : 0;
}

/* count 3-vectors from args into dst (consecutive): -1 with an error set */
static int read_vectors(PyObject *const *args, int count, double *dst) {
    for (int i = 0; i < count; i++)
        if (read_values(args[i], dst + 3 * i, 3, 0) < 0) return -1;
    return 0;
}

/* The one update of both entries: the call's t and inputs (by_q: R built from q) into io, then smc_update. */
static PyObject *run_update(update_call_t *c, int by_q) {
    c->io->t = c->t;
    c->io->use_quaternion = by_q ? 1.0 : 0.0;
    memcpy(c->io->r, c->in, N_IN * sizeof(double));
    return PyLong_FromLong(smc_update(c->P, c->io));
}

/* The extension module: update(params_address, io_address, t, r, q, R, v, w, n, m, r_des, v_des, a_des) ->
   status, the per-period call: writes the inputs into the smc_io_t (R None: built from q, the tip pose
   message's form), then smc_update. Through METH_FASTCALL (about a tenth of a ctypes call; docs/engine.md,
   "Speed"), as every entry of this module. The addresses are of an smc_params_t and an
   smc_io_t that the Python controller keeps alive. An input of the wrong shape or type raises (ValueError,
   TypeError) with nothing updated. */
static PyObject *py_update(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    update_call_t c;
    if (update_args(args, nargs, 13, "update(params, io, t, r, q, R, v, w, n, m, r_des, v_des, a_des) takes 13 arguments", &c) < 0)
        return NULL;
    int by_q = args[5] == Py_None;
    if (read_values(args[3], c.in + IN(r), 3, 0) < 0
        || (by_q ? read_values(args[4], c.in + IN(q), 4, 0) : read_values(args[5], c.in + IN(R), 9, 1)) < 0
        || read_vectors(args + 6, 7, c.in + IN(v)) < 0) /* v, w, n, m, r_des, v_des, a_des */
        return NULL;
    return run_update(&c, by_q);
}

/* A node row's layout: (row length, offset of r, R, n, m, q, omega), the engine's (model/state.py) */
enum { L_ROW, L_POS, L_ROT, L_N, L_M, L_Q, L_W, L_COUNT };
static const Py_ssize_t field_size[L_COUNT] = {0, 3, 9, 3, 3, 3, 3};

/* The tip (last) row of the node rows Y, a C-contiguous float64 buffer exported into *y (the caller releases it
   after use), with layout's offsets in lay; and out, 10 writable float64 exported into *o. NULL: an error set,
   nothing to release. */
static const double *tip_row(PyObject *Y, PyObject *layout, PyObject *out, Py_buffer *y, Py_buffer *o, Py_ssize_t *lay) {
    if (!PyTuple_Check(layout) || PyTuple_GET_SIZE(layout) != L_COUNT) {
        PyErr_SetString(PyExc_TypeError, "the node layout is a tuple (row, r, R, n, m, q, w)");
        return NULL;
    }
    for (int i = 0; i < L_COUNT; i++) {
        lay[i] = PyLong_AsSsize_t(PyTuple_GET_ITEM(layout, i));
        if (lay[i] == -1 && PyErr_Occurred()) return NULL;
    }
    if (PyObject_GetBuffer(Y, y, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) return NULL;
    if (PyObject_GetBuffer(out, o, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0) {
        PyBuffer_Release(y);
        return NULL;
    }
    Py_ssize_t n = y->len / (Py_ssize_t)sizeof(double), row = lay[L_ROW];
    int ok = y->itemsize == sizeof(double) && o->itemsize == sizeof(double) && strcmp(y->format, "d") == 0
             && strcmp(o->format, "d") == 0 && o->len >= 10 * (Py_ssize_t)sizeof(double) && row > 0 && n >= row
             && n % row == 0;
    for (int i = 1; i < L_COUNT; i++) ok = ok && lay[i] >= 0 && lay[i] + field_size[i] <= row;
    if (!ok) {
        PyBuffer_Release(y);
        PyBuffer_Release(o);
        PyErr_SetString(PyExc_ValueError, "tip: Y must be float64 node rows of the layout's length, out 10 float64");
        return NULL;
    }
    return (const double *)y->buf + (n - row);
}

/* tip(Y, layout, out): arm_tip (arm/rotations.h) on the last row of the node rows Y (tip_row: the buffers, the layout) into out.
   Through METH_FASTCALL and the buffer protocol: once per step in the closed loop. */
static PyObject *py_tip(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (arity(nargs, 3, "tip(Y, layout, out) takes 3 arguments") < 0) return NULL;
    Py_buffer y, o;
    Py_ssize_t lay[L_COUNT];
    const double *tip = tip_row(args[0], args[1], args[2], &y, &o, lay);
    if (tip == NULL) return NULL;
    arm_tip(tip + lay[L_ROT], tip + lay[L_Q], tip + lay[L_W], (double *)o.buf);
    PyBuffer_Release(&y);
    PyBuffer_Release(&o);
    Py_RETURN_NONE;
}

/* update_state(params, io, t, Y, layout, r_des, v_des, a_des, tip_out) -> status: the one-process runner's update
   from a state's node rows, tip() and update() in one call: arm_tip of Y's tip row into tip_out (the 10 values of
   RodState.tip_values), then the update that update(params, io, t, r, tip_out[:4], None, tip_out[4:7],
   tip_out[7:], n, m, r_des, v_des, a_des) makes with the tip row's r, n, m (R built from the quaternion, as the
   measurement the runner gave before: the same bits). tip_out is written before the set-point is read. */
static PyObject *py_update_state(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    update_call_t c;
    if (update_args(args, nargs, 9, "update_state(params, io, t, Y, layout, r_des, v_des, a_des, tip_out) takes 9 arguments", &c) < 0)
        return NULL;
    Py_buffer y, o;
    Py_ssize_t lay[L_COUNT];
    const double *tip = tip_row(args[3], args[4], args[8], &y, &o, lay);
    if (tip == NULL) return NULL;
    double *values = (double *)o.buf;
    arm_tip(tip + lay[L_ROT], tip + lay[L_Q], tip + lay[L_W], values);
    memcpy(c.in + IN(r), tip + lay[L_POS], 3 * sizeof(double));
    memcpy(c.in + IN(q), values, 4 * sizeof(double));
    memcpy(c.in + IN(v), values + 4, 6 * sizeof(double)); /* v, w */
    memcpy(c.in + IN(n), tip + lay[L_N], 3 * sizeof(double));
    memcpy(c.in + IN(m), tip + lay[L_M], 3 * sizeof(double));
    PyBuffer_Release(&y);
    PyBuffer_Release(&o);
    if (read_vectors(args + 5, 3, c.in + IN(r_des)) < 0) return NULL; /* r_des, v_des, a_des */
    return run_update(&c, 1);
}

/* The address of an smc_params_t the Python side keeps alive (a ctypes structure's); NULL: an error set. */
static const smc_params_t *params_at(PyObject *address) {
    const smc_params_t *P = (const smc_params_t *)PyLong_AsVoidPtr(address);
    if (P == NULL && !PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "null params address");
    return P;
}

/* n writable float64 of obj (C-contiguous) exported into *b (the caller releases it); -1: an error set. */
static int out_values(PyObject *obj, Py_buffer *b, Py_ssize_t n) {
    if (PyObject_GetBuffer(obj, b, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0) return -1;
    if (b->itemsize != sizeof(double) || b->format == NULL || strcmp(b->format, "d") != 0
        || b->len != n * (Py_ssize_t)sizeof(double)) {
        PyBuffer_Release(b);
        PyErr_Format(PyExc_ValueError, "a controller output must be %zd writable float64", n);
        return -1;
    }
    return 0;
}

/* estimate(params, r, R, v, w, acceleration or None, n_out, m_out): smc_estimate (estimator.py). */
static PyObject *py_estimate(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    double r[3], R[9], v[3], w[3], acc[3] = {0.0, 0.0, 0.0};
    Py_buffer n_out, m_out;
    if (arity(nargs, 8, "estimate(params, r, R, v, w, acceleration, n_out, m_out) takes 8 arguments") < 0) return NULL;
    const smc_params_t *P = params_at(args[0]);
    int has_acc = args[5] != Py_None;
    if (P == NULL || read_values(args[1], r, 3, 1) < 0 || read_values(args[2], R, 9, 1) < 0
        || read_values(args[3], v, 3, 1) < 0 || read_values(args[4], w, 3, 1) < 0
        || (has_acc && read_values(args[5], acc, 3, 1) < 0))
        return NULL;
    if (out_values(args[6], &n_out, 3) < 0) return NULL;
    if (out_values(args[7], &m_out, 3) < 0) {
        PyBuffer_Release(&n_out);
        return NULL;
    }
    smc_estimate(P, r, R, v, w, acc, has_acc, (double *)n_out.buf, (double *)m_out.buf);
    PyBuffer_Release(&n_out);
    PyBuffer_Release(&m_out);
    Py_RETURN_NONE;
}

/* The box (lo, hi) and the outputs (p, w) of an allocation, args[0..3]; -1: an error set, nothing to release. */
static int allocation_args(PyObject *const *args, double *lo, double *hi, Py_buffer *p, Py_buffer *w) {
    if (read_values(args[0], lo, 3, 1) < 0 || read_values(args[1], hi, 3, 1) < 0) return -1;
    if (out_values(args[2], p, 3) < 0) return -1;
    if (out_values(args[3], w, 3) < 0) {
        PyBuffer_Release(p);
        return -1;
    }
    return 0;
}

/* allocate_equal(params, fz, lo, hi, p_out, w_out) -> fz met (0 or 1): smc_allocate_equal (allocation.py). */
static PyObject *py_allocate_equal(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    double lo[3], hi[3];
    Py_buffer p, w;
    if (arity(nargs, 6, "allocate_equal(params, fz, lo, hi, p_out, w_out) takes 6 arguments") < 0) return NULL;
    const smc_params_t *P = params_at(args[0]);
    if (P == NULL) return NULL;
    double fz = PyFloat_AsDouble(args[1]);
    if ((fz == -1.0 && PyErr_Occurred()) || allocation_args(args + 2, lo, hi, &p, &w) < 0) return NULL;
    int met = smc_allocate_equal(P, fz, lo, hi, (double *)p.buf, (double *)w.buf);
    PyBuffer_Release(&p);
    PyBuffer_Release(&w);
    return PyLong_FromLong(met);
}

/* allocate_moment(params, fz, mxy, lo, hi, p_out, w_out) -> (fz met, moment fraction): smc_allocate_moment. */
static PyObject *py_allocate_moment(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    double mxy[2], lo[3], hi[3], fraction = 0.0;
    Py_buffer p, w;
    if (arity(nargs, 7, "allocate_moment(params, fz, mxy, lo, hi, p_out, w_out) takes 7 arguments") < 0) return NULL;
    const smc_params_t *P = params_at(args[0]);
    if (P == NULL) return NULL;
    double fz = PyFloat_AsDouble(args[1]);
    if ((fz == -1.0 && PyErr_Occurred()) || read_values(args[2], mxy, 2, 1) < 0
        || allocation_args(args + 3, lo, hi, &p, &w) < 0)
        return NULL;
    int met = smc_allocate_moment(P, fz, mxy, lo, hi, (double *)p.buf, (double *)w.buf, &fraction);
    PyBuffer_Release(&p);
    PyBuffer_Release(&w);
    return Py_BuildValue("(id)", met, fraction);
}

/* saturate(sat_clip, phi, x, out): smc_saturate of the float64 values x into out (as many). */
static PyObject *py_saturate(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    Py_buffer x, out;
    if (arity(nargs, 4, "saturate(sat_clip, phi, x, out) takes 4 arguments") < 0) return NULL;
    long sat_clip = PyLong_AsLong(args[0]);
    if (sat_clip == -1 && PyErr_Occurred()) return NULL;
    double phi = PyFloat_AsDouble(args[1]);
    if (phi == -1.0 && PyErr_Occurred()) return NULL;
    if (PyObject_GetBuffer(args[2], &x, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) return NULL;
    Py_ssize_t n = x.len / (Py_ssize_t)sizeof(double);
    if (x.itemsize != sizeof(double) || x.format == NULL || strcmp(x.format, "d") != 0) {
        PyBuffer_Release(&x);
        PyErr_SetString(PyExc_ValueError, "saturate: x must be C-contiguous float64");
        return NULL;
    }
    if (out_values(args[3], &out, n) < 0) {
        PyBuffer_Release(&x);
        return NULL;
    }
    smc_saturate((int)sat_clip, phi, (const double *)x.buf, (double *)out.buf, (long)n);
    PyBuffer_Release(&x);
    PyBuffer_Release(&out);
    Py_RETURN_NONE;
}

/* sizes() -> (sizeof smc_params_t, sizeof smc_io_t), checked by _native.py against its ctypes mirrors. */
static PyObject *py_sizes(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self, (void)args;
    if (arity(nargs, 0, "sizes() takes no arguments") < 0) return NULL;
    long out[2];
    smc_sizes(out);
    return Py_BuildValue("(ll)", out[0], out[1]);
}

static PyMethodDef smc_methods[] = {
    {"estimate", (PyCFunction)(void (*)(void))py_estimate, METH_FASTCALL,
     "estimate(params, r, R, v, w, acceleration, n_out, m_out): the Kelvin-Voigt tip wrench estimate (smc_estimate)."},
    {"allocate_equal", (PyCFunction)(void (*)(void))py_allocate_equal, METH_FASTCALL,
     "allocate_equal(params, fz, lo, hi, p_out, w_out) -> int: equal pressures in the box; 1 when fz is met."},
    {"allocate_moment", (PyCFunction)(void (*)(void))py_allocate_moment, METH_FASTCALL,
     "allocate_moment(params, fz, mxy, lo, hi, p_out, w_out) -> (int, float): fz met, share of the moment met."},
    {"saturate", (PyCFunction)(void (*)(void))py_saturate, METH_FASTCALL,
     "saturate(sat_clip, phi, x, out): eq. 21 as printed (sat_clip 0) or clip(x / phi, -1, 1) into out."},
    {"sizes", (PyCFunction)(void (*)(void))py_sizes, METH_FASTCALL,
     "sizes() -> (int, int): sizeof smc_params_t and smc_io_t."},
    {"update", (PyCFunction)(void (*)(void))py_update, METH_FASTCALL,
     "update(params, io, t, r, q, R, v, w, n, m, r_des, v_des, a_des) -> int: one control update (smc_update) "
     "of these inputs; 0 when finite."},
    {"tip", (PyCFunction)(void (*)(void))py_tip, METH_FASTCALL,
     "tip(Y, (row, r, R, n, m, q, w), out): the tip's quaternion, velocity and angular velocity (arm_tip) into out."},
    {"update_state", (PyCFunction)(void (*)(void))py_update_state, METH_FASTCALL,
     "update_state(params, io, t, Y, (row, r, R, n, m, q, w), r_des, v_des, a_des, tip_out) -> int: tip() into "
     "tip_out and the update of the tip row's measurement (R from the quaternion); 0 when finite."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef smc_module = {PyModuleDef_HEAD_INIT, "_smc",
                                        "C kernel of the controller (its laws; METH_FASTCALL entries).", -1,
                                        smc_methods};

PyMODINIT_FUNC PyInit__smc(void) { return PyModule_Create(&smc_module); }
