/*
 * The hot kernel of the Cosserat rod model: the spatial ODE (docs/model.md "The equations"; written once, for
 * one and for two lanes, in _kernel_ode.h), its integration base -> tip, the tip residual and the Newton shooting
 * solve, and the tip measurement (arm/rotations.h, shared with the controller). The common step and the tip are
 * called through the module entries step() and tip() (METH_FASTCALL), the rare paths through ctypes
 * (softarm_ros/model/kernel.py).
 *
 * State per node (24 doubles): r[3], R[9] (row-major, columns are d1 d2 d3), n[3], m[3], q[3], w[3].
 * Frames: r, n, m in the base frame; v, u, q, w in the body frame.
 *
 * Spatial scheme: Heun (explicit trapezoid) for r, n, m, q, w and its Lie-group form for R,
 *   R_{k+1} = R_k exp(ds/2 (u_k + u~_{k+1})),
 * second order in ds and orthonormal to round-off (exp via Rodrigues' formula).
 *
 * Evaluation points: 2N + 1 per integration: the nodes k = 0..N (row k; row N is the tip, used by
 * the boundary condition) and Heun's predicted point of node k + 1 (row N + 1 + k). Each row has its
 * history (12 doubles: v_h, u_h, q_h, w_h, so that y_t = c0 y + y_h, eq. 28) and reports its values
 * S = (v, u, q, w). The caller (rod.py) builds the predicted points' histories from the node's
 * history and the lagged offset between predicted and node values, which makes a rod at rest an
 * exact fixed point (dynamics at rest = statics) without adding undamped modes.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stddef.h>
#include <string.h>

#include "../arm/rotations.h" /* the tip measurement (arm_tip), shared with the controller */

typedef struct {
    int N;               /* spatial steps; N + 1 nodes */
    double L;            /* reference length L0 */
    double rhoA;         /* rho * A */
    double rhoJ[3];      /* rho * diag(I11, I22, I33) */
    double Kl[3];        /* diag(GA, GA, EA)                 eq. 12 */
    double Vl[3];        /* diag(eta A, eta A, 3 eta A)      eq. 12 */
    double Kt[3];        /* diag(E I11, E I22, G I33)        eq. 12 */
    double Vt[3];        /* diag(3 eta I11, 3 eta I22, eta I33) eq. 12 */
    double G[3];         /* gravity, base frame */
    double F[3];         /* chamber forces F_i = P_i A_i      eq. 5 */
    double p[9];         /* chamber centres p_i (rows), body frame, eq. 10 */
    double mt;           /* tip mass */
    double Jt[3];        /* tip inertia, body frame */
    double Fdis[3];      /* tip disturbance force */
    double Mdis[3];      /* tip disturbance moment */
    int dis_body;        /* 1: Fdis, Mdis are in the tip's body frame; 0: base frame */
    double c0;           /* BDF-alpha c0 (0 in statics) */
} rod_t;

#define NY 24
#define NS 12 /* stage values v, u, q, w */
#define NH 12
/* Newton (sa_solve) refreshes its reused Jacobian when an iteration reduces the residual by less than this factor.
   With the adaptive warm start (sa_step) 0.6 takes the fewest integrations on the stiff undamped cantilever at
   dt = 2 ms and 1 ms (0.3 refreshed it nearly every step; docs/engine.md, "Speed"). */
#define SLOW_RATIO 0.6
/* A step that took this many Newton iterations or more starts the next one with a fresh Jacobian (sa_step): its
   reused one has drifted from the state's (the undamped cantilever: 4.6 iterations a step on the reused one, 1.8
   on a fresh one), and with the pairwise Jacobian (3 integrations' time) the refresh pays (docs/engine.md). */
#define REFRESH_AFTER 5
/* The warm start extrapolates n(0), m(0) from the last NG steps' solutions: orders 1 .. NG - 1 (sa_step). */
#define NG 10
/* ... and a higher order is taken only where it predicts a residual this many times smaller than the best lower
   one, when the step's inputs changed (a closed loop: its smoothness in time is the inputs', and the last step's
   prediction errors estimate it noisily; docs/engine.md "Speed") */
#define VARIED_MARGIN 16.0

/* The layouts shared with Python (kernel.py NODE_DTYPE, STAGE_DTYPE, RodStruct, StepStruct), checked
   there at load against sa_layout(): a field added on one side only fails loudly. The kernel indexes a
   node's 24 doubles through these offsets (in doubles). */
typedef struct { double r[3], R[9], n[3], m[3], q[3], w[3]; } node_t;  /* one row of Y */
typedef struct { double v[3], u[3], q[3], w[3]; } stage_t;            /* one row of S (and of hist) */
enum { Y_R = 3, Y_N = 12, Y_M = 15, Y_Q = 18, Y_W = 21 };
_Static_assert(sizeof(node_t) == NY * sizeof(double), "node_t is NY doubles");
_Static_assert(sizeof(stage_t) == NS * sizeof(double), "stage_t is NS doubles");
_Static_assert(offsetof(node_t, R) == Y_R * sizeof(double) && offsetof(node_t, n) == Y_N * sizeof(double) &&
               offsetof(node_t, m) == Y_M * sizeof(double) && offsetof(node_t, q) == Y_Q * sizeof(double) &&
               offsetof(node_t, w) == Y_W * sizeof(double), "node_t offsets");

/* HOT: inlined into their callers (the cantilever's step 14 % faster, results bit-identical) */
#define HOT static inline __attribute__((always_inline))

/* Body-frame pressure couple M_p = sum_i p_i x (F_i e3)   (eq. 5) */
static void pressure_couple(const rod_t *P, double *Mp)
{
    Mp[0] = Mp[1] = Mp[2] = 0.0;
    for (int i = 0; i < 3; i++) {
        const double *pi = P->p + 3 * i;
        /* p x e3 = (p_y, -p_x, 0) */
        Mp[0] += P->F[i] * pi[1];
        Mp[1] -= P->F[i] * pi[0];
    }
}

/* What rhs() needs of rod_t that is the same at every node of an integration, computed once per integration:
   the reciprocals of the Kelvin-Voigt stiffnesses (eq. 11-12 solved for v, u), sum F_i and M_p (eq. 5). */
typedef struct {
    double iKl[3], iKt[3]; /* 1 / (K_l + c0 V_l), 1 / (K_t + c0 V_t) */
    double Fsum;
    double Mp[3];
} node_ctx_t;

static void node_ctx(const rod_t *P, node_ctx_t *C)
{
    for (int i = 0; i < 3; i++) {
        C->iKl[i] = 1.0 / (P->Kl[i] + P->c0 * P->Vl[i]);
        C->iKt[i] = 1.0 / (P->Kt[i] + P->c0 * P->Vt[i]);
    }
    C->Fsum = P->F[0] + P->F[1] + P->F[2];
    pressure_couple(P, C->Mp);
}

/* The ODE (_kernel_ode.h) for one integration (double) and for two at a time (the Jacobian's, SSE2 lanes). */
#define T double
#define NAME(f) f
#define SPLAT(x) (x)
#define LANES 1
#define LANE(x, l) (x)
#include "_kernel_ode.h"
#undef T
#undef NAME
#undef SPLAT
#undef LANES
#undef LANE

typedef double v2d __attribute__((vector_size(16)));
#define SPLAT2(x) ((v2d){(x), (x)})
#define T v2d
#define NAME(f) f##_v2
#define SPLAT(x) SPLAT2(x)
#define LANES 2
#define LANE(x, l) ((x)[l])
#include "_kernel_ode.h"
#undef T
#undef NAME
#undef SPLAT
#undef LANES
#undef LANE

/*
 * Heun steps from node k0 to node k1 (0 <= k0 < k1 <= N) on the state y (24 doubles, updated in
 * place to the state at node k1). Writes Y rows k0..k1-1 and the S rows of nodes k0..k1-1 and of
 * their predicted points when non-NULL. When k1 == N it also evaluates the tip (Y and S row N) and
 * writes the tip residual to res. Returns 0, or 1 on a non-finite number.
 */
static int advance(const rod_t *P, const double *hist, double *y, int k0, int k1, double *Y, double *S,
                   double *res)
{
    const int N = P->N;
    const double ds = P->L / N;
    /* Each node's state and values are computed in place in their rows of Y and S (or in local buffers where
       those are NULL or the row is not this call's): no copies (they were a tenth of an integration). */
    double d1[NY], buf[2][NY], zb[2][NS];
    node_ctx_t C;
    node_ctx(P, &C);
    const double *cur = y;
    if (Y) {
        memcpy(Y + (size_t)k0 * NY, y, NY * sizeof(double));
        cur = Y + (size_t)k0 * NY;
    }
    for (int k = k0; k < k1; k++) {
        double *z1 = S ? S + (size_t)k * NS : zb[0];
        double *z2 = S ? S + (size_t)(N + 1 + k) * NS : zb[1];
        double *nxt = Y && (k + 1 < k1 || k1 == N) ? Y + (size_t)(k + 1) * NY : buf[k & 1];
        heun(P, &C, ds, cur, hist + (size_t)k * NH, hist + (size_t)(N + 1 + k) * NH, z1, z2, nxt);
        cur = nxt;
    }
    if (cur != y) memcpy(y, cur, NY * sizeof(double));
    for (int i = 0; i < NY; i++)
        if (!isfinite(y[i])) {
            if (k1 == N)
                for (int j = 0; j < 6; j++) res[j] = INFINITY;
            return 1;
        }
    if (k1 == N) {
        if (S) rhs(P, &C, y, hist + (size_t)N * NH, d1, S + (size_t)N * NS); /* the tip's values */
        tip_residual(P, y, hist + (size_t)N * NH, res);
        for (int i = 0; i < 6; i++)
            if (!isfinite(res[i])) return 1;
    }
    return 0;
}

/*
 * Integrate base -> tip from the guess g = (n(0), m(0)) with the base conditions r = 0, R = I,
 * q = w = 0 (eq. 16). hist and S have 2N + 1 rows of 12 (see "Evaluation points"). Fills Y
 * (N+1 x 24) and S when non-NULL; writes the tip residual. Returns 0, or 1 on a non-finite number.
 */
int sa_integrate(const rod_t *P, const double *hist, const double *g, double *Y, double *S, double *res)
{
    double y[NY];
    memset(y, 0, sizeof y);
    y[Y_R] = y[Y_R + 4] = y[Y_R + 8] = 1.0;
    memcpy(y + Y_N, g, 6 * sizeof(double));
    return advance(P, hist, y, 0, P->N, Y, S, res);
}

/*
 * One segment of multiple shooting (docs/model.md "Conditioning"): from the full state y0 at node k0
 * to node k1; yend receives the state at k1 and, when k1 == N, res the tip residual. Y and S as in
 * advance(). Returns 0, or 1 on a non-finite number.
 */
int sa_integrate_range(const rod_t *P, const double *hist, const double *y0, int k0, int k1, double *Y,
                       double *S, double *yend, double *res)
{
    if (k0 < 0 || k1 > P->N || k0 >= k1) return 1;
    memcpy(yend, y0, NY * sizeof(double));
    return advance(P, hist, yend, k0, k1, Y, S, res);
}

static double norm6(const double *r)
{
    double s = 0.0;
    for (int i = 0; i < 6; i++) s += r[i] * r[i];
    return sqrt(s);
}

/* Solve the 6x6 system A x = b by Gaussian elimination with partial pivoting. Returns 0 or 1 (singular). */
static int solve6(const double *Ain, const double *b, double *x)
{
    double A[36], c[6];
    memcpy(A, Ain, sizeof A);
    memcpy(c, b, sizeof c);
    for (int col = 0; col < 6; col++) {
        int piv = col;
        double best = fabs(A[6 * col + col]);
        for (int r = col + 1; r < 6; r++)
            if (fabs(A[6 * r + col]) > best) { best = fabs(A[6 * r + col]); piv = r; }
        if (!(best > 0.0) || !isfinite(best)) return 1;
        if (piv != col) {
            for (int j = 0; j < 6; j++) { double t = A[6 * col + j]; A[6 * col + j] = A[6 * piv + j]; A[6 * piv + j] = t; }
            double t = c[col]; c[col] = c[piv]; c[piv] = t;
        }
        for (int r = col + 1; r < 6; r++) {
            double f = A[6 * r + col] / A[6 * col + col];
            for (int j = col; j < 6; j++) A[6 * r + j] -= f * A[6 * col + j];
            c[r] -= f * c[col];
        }
    }
    for (int r = 5; r >= 0; r--) {
        double s = c[r];
        for (int j = r + 1; j < 6; j++) s -= A[6 * r + j] * x[j];
        x[r] = s / A[6 * r + r];
    }
    for (int i = 0; i < 6; i++)
        if (!isfinite(x[i])) return 1;
    return 0;
}

/* Forward-difference Jacobian of the residual (row-major J[6*i + j] = d res_i / d g_j). The six perturbed
   integrations run two at a time in the lanes of heun_v2 (_kernel_ode.h): the integration is latency-bound, so
   a pair takes little longer than one (the six: 3.05 integrations' time, against 6), and each lane does the
   scalar integration's operations in its order, so the columns are those of six scalar integrations. */
static int jacobian(const rod_t *P, const double *hist, const double *g, const double *r0, double *J, int *evals)
{
    const int N = P->N;
    const double ds = P->L / N;
    node_ctx_t C;
    node_ctx(P, &C);
    for (int j = 0; j < 6; j += 2) {
        v2d y[2][NY], z1[NS], z2[NS], res[6];
        double hstep[2];
        for (int i = 0; i < NY; i++) y[0][i] = SPLAT2(0.0);
        y[0][Y_R] = y[0][Y_R + 4] = y[0][Y_R + 8] = SPLAT2(1.0);
        for (int i = 0; i < 6; i++) y[0][Y_N + i] = SPLAT2(g[i]);
        for (int l = 0; l < 2; l++) {
            const double scale = j + l < 3 ? 1.0 : P->L;
            hstep[l] = 1e-7 * (fabs(g[j + l]) + 1e-3 * scale + 1e-12);
            y[0][Y_N + j + l][l] = g[j + l] + hstep[l];
        }
        int c = 0;
        for (int k = 0; k < N; k++, c ^= 1)
            heun_v2(P, &C, ds, y[c], hist + (size_t)k * NH, hist + (size_t)(N + 1 + k) * NH, z1, z2, y[c ^ 1]);
        *evals += 2;
        for (int i = 0; i < NY; i++)
            if (!isfinite(y[c][i][0]) || !isfinite(y[c][i][1])) return 1;
        tip_residual_v2(P, y[c], hist + (size_t)N * NH, res);
        for (int l = 0; l < 2; l++)
            for (int i = 0; i < 6; i++) {
                if (!isfinite(res[i][l])) return 1;
                J[6 * i + j + l] = (res[i][l] - r0[i]) / hstep[l];
            }
    }
    return 0;
}

/* How a solve went (kernel.py SolveInfo). */
typedef struct {
    int iterations;   /* Newton iterations */
    int evaluations;  /* base-to-tip integrations */
    int jacobians;    /* finite-difference Jacobians */
    int stretch_row;  /* evaluation row of the smallest stretch v3 (see "Evaluation points") */
    int overflows;    /* integrations that returned a non-finite number */
    double residual;  /* final residual norm */
    double min_stretch; /* the smallest stretch v3 over every evaluation point */
} solve_info_t;

/* BDF-alpha coefficients (eq. 28): y_t(i) = c0 y(i) + c1 y(i-1) + c2 y(i-2) + d1 y_t(i-1). */
typedef struct { double c0, c1, c2, d1; } bdf_t;

/* The smallest stretch v3 over the 2N + 1 evaluation points of S; its row in *row. */
double sa_min_stretch(int N, const double *S, int *row)
{
    double best = INFINITY;
    int at = 0;
    for (int k = 0; k < 2 * N + 1; k++)
        if (!(S[(size_t)k * NS + 2] >= best)) { best = S[(size_t)k * NS + 2]; at = k; }
    *row = at;
    return best;
}

/*
 * Newton shooting with a finite-difference Jacobian, Broyden updates between refreshes and an
 * Armijo backtracking line search. J (row-major 6x6) is reused across calls when *jac_ok is set.
 * On return g holds the best guess found, Y/S the matching state (the integration of the accepted
 * iterate is kept, not repeated) and info how it went. Returns 0 converged, 1 iteration limit,
 * 2 stalled (no descent even with a fresh Jacobian), 3 non-finite integration, 4 converged to a
 * state outside the model (stretch v3 <= 0 somewhere: the rod passes through itself).
 */
int sa_solve(const rod_t *P, const double *hist, double *g, double *J, int *jac_ok, double tol, int maxit,
             double *Y, double *S, solve_info_t *info)
{
    double r[6], rn[6], dx[6], gn[6], s[6], y6[6], Js[6];
    int evals = 0, jacs = 0, it = 0, status = 1, fresh = 0;
    int bad = sa_integrate(P, hist, g, Y, S, r);
    info->overflows = bad;
    int have = !bad; /* Y, S hold the integration of g */
    evals++;
    info->min_stretch = NAN;
    info->stretch_row = 0;
    if (bad) {
        info->iterations = 0; info->residual = INFINITY; info->evaluations = evals; info->jacobians = 0;
        return 3;
    }
    double f = norm6(r);
    while (f > tol) {
        if (it >= maxit) { status = 1; goto done; }
        if (!*jac_ok) {
            if (jacobian(P, hist, g, r, J, &evals)) { info->overflows++; status = 3; goto done; }
            jacs++;
            *jac_ok = 1;
            fresh = 1;
        }
        double neg[6];
        for (int i = 0; i < 6; i++) neg[i] = -r[i];
        if (solve6(J, neg, dx)) {
            if (fresh) { status = 2; goto done; }
            *jac_ok = 0;
            continue;
        }
        double lam = 1.0, fn = INFINITY;
        int accepted = 0;
        for (int ls = 0; ls < 12; ls++) {
            for (int i = 0; i < 6; i++) gn[i] = g[i] + lam * dx[i];
            int b2 = sa_integrate(P, hist, gn, Y, S, rn);
            info->overflows += b2;
            have = 0;
            evals++;
            fn = b2 ? INFINITY : norm6(rn);
            if (fn <= (1.0 - 1e-4 * lam) * f) { accepted = 1; break; }
            lam *= 0.5;
        }
        it++;
        if (!accepted) {
            if (fresh) { status = 2; goto done; }
            *jac_ok = 0; /* stale Jacobian: refresh and try again */
            continue;
        }
        /* Broyden's good update: J += ((r_n - r) - J s) s^T / (s^T s) */
        double ss = 0.0;
        for (int i = 0; i < 6; i++) { s[i] = gn[i] - g[i]; ss += s[i] * s[i]; }
        if (ss > 0.0) {
            for (int i = 0; i < 6; i++) {
                Js[i] = 0.0;
                for (int j = 0; j < 6; j++) Js[i] += J[6 * i + j] * s[j];
                y6[i] = (rn[i] - r[i]) - Js[i];
            }
            for (int i = 0; i < 6; i++)
                for (int j = 0; j < 6; j++) J[6 * i + j] += y6[i] * s[j] / ss;
        }
        int slow = fn > SLOW_RATIO * f;
        memcpy(g, gn, sizeof gn);
        memcpy(r, rn, sizeof rn);
        have = 1;
        f = fn;
        fresh = 0;
        if (slow) *jac_ok = 0;
    }
    status = 0;
done:
    if (!have) {
        sa_integrate(P, hist, g, Y, S, r);
        evals++;
        f = norm6(r);
    }
    info->iterations = it;
    info->residual = f;
    info->evaluations = evals;
    info->jacobians = jacs;
    if (S) {
        info->min_stretch = sa_min_stretch(P->N, S, &info->stretch_row);
        if (status == 0 && !(info->min_stretch > 0.0)) status = 4;
    }
    return status;
}

/*
 * The history y_h of eq. 28 (y_t = c0 y + y_h) at the 2N + 1 evaluation points, from the node values
 * of the last two steps y1, y2 ((N+1) x NS), the last rate yd1 and the offsets of the predicted points
 * from their nodes at the last solve (N x NS; see rod.py _history for why the predicted points take
 * the node's history minus c0 times the lagged offset).
 */
void sa_history(int N, const bdf_t *c, const double *y1, const double *y2, const double *yd1,
                const double *offset, double *hist)
{
    const size_t nn = (size_t)(N + 1) * NS;
    for (size_t i = 0; i < nn; i++) hist[i] = c->d1 * yd1[i] + c->c1 * y1[i] + c->c2 * y2[i];
    for (size_t i = 0; i < (size_t)N * NS; i++) hist[nn + i] = hist[NS + i] - c->c0 * offset[i];
}

/*
 * Shift the eq. 28 history after a converged solve S (values at the evaluation points) with its
 * history hist: y2 <- y1, y1 <- y (the node rows of S), yd1 <- c0 y + y_h, offset <- the predicted
 * points' values minus their nodes'.
 */
void sa_accept(int N, double c0, const double *S, const double *hist, double *y1, double *y2, double *yd1,
               double *offset)
{
    const size_t nn = (size_t)(N + 1) * NS;
    memcpy(y2, y1, nn * sizeof(double));
    for (size_t i = 0; i < nn; i++) {
        y1[i] = S[i];
        yd1[i] = c0 * S[i] + hist[i];
    }
    for (size_t i = 0; i < (size_t)N * NS; i++) offset[i] = S[nn + i] - S[NS + i];
}

/* The common dynamic step (kernel.py StepStruct): buffers owned by Python, allocated once. */
typedef struct {
    double *y1, *y2, *yd1; /* (N+1) x NS: node values of the last two steps, the last rate */
    double *offset;        /* N x NS */
    double *hist;          /* (2N+1) x NH, work */
    double *gh;            /* NG x 6: n(0), m(0) of the last NG steps, the newest first */
    double *rh;            /* NG: the final residual norms of those solutions (their accuracy, for the warm start) */
    double *J;             /* 6 x 6, reused across steps */
    double *Y, *S;         /* results: (N+1) x NY node states, (2N+1) x NS values */
    bdf_t coef;
    double tol;
    int maxit;
    int jac_ok;
    int order;             /* the next warm start's extrapolation order, 1 .. NG - 1 (set by the last step, see sa_step) */
    int varied;            /* set by the caller: this step's inputs differ from the last one's (sa_step clears it) */
    double area;           /* chamber area A_i: py_step writes F_i = P_i A_i (eq. 5) into rod_t */
    int status;
    solve_info_t info;
} step_t;

/* |J (a - b)|^2: the residual a guess b would leave, to first order, if a is the solution */
static double predicted_residual2(const double *J, const double *a, const double *b)
{
    double s = 0.0;
    for (int i = 0; i < 6; i++) {
        double r = 0.0;
        for (int j = 0; j < 6; j++) r += J[6 * i + j] * (a[j] - b[j]);
        s += r * r;
    }
    return s;
}

/* The extrapolation of order p (1 .. NG - 1) to the next step from gh (newest first), the polynomial through the
   last p + 1 solutions: pred = sum_i c_pi gh[i], c_pi = (-1)^i C(p + 1, i + 1), i = 0 .. p (order 1: 2 g(i-1) -
   g(i-2)). */
static const double EXTRAPOLATION[NG][NG] = {
    {0},
    {2, -1},
    {3, -3, 1},
    {4, -6, 4, -1},
    {5, -10, 10, -5, 1},
    {6, -15, 20, -15, 6, -1},
    {7, -21, 35, -35, 21, -7, 1},
    {8, -28, 56, -70, 56, -28, 8, -1},
    {9, -36, 84, -126, 126, -84, 36, -9, 1},
    {10, -45, 120, -210, 252, -210, 120, -45, 10, -1}};

static void extrapolate(const double *gh, int p, double *pred)
{
    for (int j = 0; j < 6; j++) {
        double s = 0.0;
        for (int i = 0; i <= p; i++) s += EXTRAPOLATION[p][i] * gh[6 * i + j];
        pred[j] = s;
    }
}

/*
 * One BDF-alpha step (eq. 28) by single shooting: the history, the warm start, the Newton solve with the
 * reused Jacobian and, when it converged, the history shift. No allocation. Returns the solve's status (0:
 * the step is taken; otherwise nothing of the history has changed and the caller takes its rare paths: a
 * fresh Jacobian, multiple shooting, sub-steps).
 * Warm start: the extrapolation of n(0), m(0) of the order (1 .. NG - 1) expected to leave the smallest residual
 * at this step: the residual it would have left (through J) at the last step, plus what it makes of the solutions'
 * own errors (each solved to its final residual r_i; the order amplifies them by its coefficients: sum c_pi^2
 * r_i^2). A swinging rod gains with each order (the undamped cantilever at dt = 2 ms: about 15x closer per
 * order, docs/engine.md "Speed"); near a steady state the solutions' errors dominate and a low order wins, so
 * that a step may need no iteration. After an input change a higher order must score VARIED_MARGIN times
 * better than the best lower one.
 */
int sa_step(const rod_t *P, step_t *W)
{
    const int N = P->N;
    double g[6], pred[6];
    sa_history(N, &W->coef, W->y1, W->y2, W->yd1, W->offset, W->hist);
    extrapolate(W->gh, W->order < 1 ? 1 : W->order > NG - 1 ? NG - 1 : W->order, g);
    if (W->info.iterations >= REFRESH_AFTER) W->jac_ok = 0; /* the last step's solve */
    W->status = sa_solve(P, W->hist, g, W->J, &W->jac_ok, W->tol, W->maxit, W->Y, W->S, &W->info);
    const double margin = W->varied ? VARIED_MARGIN * VARIED_MARGIN : 1.0; /* on squared residuals */
    W->varied = 0;
    if (W->status) return W->status;
    memmove(W->rh + 1, W->rh, (NG - 1) * sizeof(double));
    W->rh[0] = W->info.residual;
    double best = INFINITY;
    for (int p = 1; p < NG; p++) {
        extrapolate(W->gh, p, pred);
        double noise = 0.0; /* the solutions' errors as this order passes them on (squared, through J) */
        for (int i = 0; i <= p; i++) noise += EXTRAPOLATION[p][i] * EXTRAPOLATION[p][i] * W->rh[i] * W->rh[i];
        const double score = predicted_residual2(W->J, g, pred) + noise;
        if (score * margin < best) { best = score; W->order = p; }
    }
    sa_accept(N, W->coef.c0, W->S, W->hist, W->y1, W->y2, W->yd1, W->offset);
    memmove(W->gh + 6, W->gh, (NG - 1) * 6 * sizeof(double));
    memcpy(W->gh, g, 6 * sizeof(double));
    return 0;
}

/*
 * Multiple shooting (docs/model.md "Conditioning"; multishoot.py has the design): the rod split at nodes
 * b_0 = 0 < ... < b_M = N, unknowns g = (n(0), m(0)) and 18 per inner boundary (r, a rotation increment,
 * n, m, q, w), equations continuity at every inner boundary (r, R, n, m, q, w) and the tip conditions.
 * The Jacobian is built by finite differences segment by segment and reused across calls while Newton
 * converges fast (chord iterations); buffers are Python's (kernel.MultiWork), allocated once per M.
 */
typedef struct {
    int M;             /* segments */
    int n;             /* unknowns: 6 + 18 (M - 1) */
    int *b;            /* M + 1 boundaries (node indices) */
    double *starts;    /* M x NY: segment starts (the first is the base state from g) */
    double *ends;      /* M x NY */
    double *F;         /* n */
    double *J;         /* n x n, row-major, reused while jac_ok */
    double *tmp;       /* n x n + 3 n + 2 M NY doubles of work */
    double tol;
    int maxit;
    int jac_ok;
    solve_info_t info;
} multi_t;

static void ms_base(const double *g, double *y)
{
    memset(y, 0, NY * sizeof(double));
    y[Y_R] = y[Y_R + 4] = y[Y_R + 8] = 1.0; /* r = q = w = 0, R = I at the base (eq. 16) */
    memcpy(y + Y_N, g, 6 * sizeof(double));
}

/* y moved by the 18 increments d: r + dr, R exp(dphi^), (n, m, q, w) + d */
static void ms_perturb(const double *y, const double *d, double *out)
{
    memcpy(out, y, NY * sizeof(double));
    for (int i = 0; i < 3; i++) out[i] += d[i];
    rot_step(y + Y_R, d + 3, out + Y_R);
    for (int i = 0; i < 12; i++) out[Y_N + i] += d[6 + i];
}

/* continuity residual (18) of a segment start against the previous segment's end */
static void ms_mismatch(const double *start, const double *end, double *out)
{
    const double *Re = end + Y_R, *Rs = start + Y_R;
    double A[9];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            A[3 * i + j] = Re[i] * Rs[j] + Re[3 + i] * Rs[3 + j] + Re[6 + i] * Rs[6 + j]; /* Re^T Rs */
    for (int i = 0; i < 3; i++) out[i] = start[i] - end[i];
    out[3] = 0.5 * (A[7] - A[5]);
    out[4] = 0.5 * (A[2] - A[6]);
    out[5] = 0.5 * (A[3] - A[1]);
    for (int i = 0; i < 12; i++) out[6 + i] = start[Y_N + i] - end[Y_N + i];
}

/* Integrate segment j from y0; end state to yend, tip residual to res (last segment). 0 or 1 (non-finite). */
static int ms_segment(const rod_t *P, const double *hist, const multi_t *W, int j, const double *y0, double *yend,
                      double *res, int *evals)
{
    (*evals)++;
    memcpy(yend, y0, NY * sizeof(double));
    return advance(P, hist, yend, W->b[j], W->b[j + 1], NULL, NULL, res);
}

/* The residual F of the starts; ends filled. 0, or 1 on a non-finite integration. */
static int ms_residual(const rod_t *P, const double *hist, const multi_t *W, const double *starts, double *ends,
                       double *F, int *evals)
{
    const int M = W->M;
    double res[6];
    for (int j = 0; j < M; j++) {
        if (ms_segment(P, hist, W, j, starts + (size_t)j * NY, ends + (size_t)j * NY, res, evals)) return 1;
        if (j < M - 1) ms_mismatch(starts + (size_t)(j + 1) * NY, ends + (size_t)j * NY, F + 18 * j);
        else memcpy(F + 18 * j, res, sizeof res);
    }
    return 0;
}

static int ms_jacobian(const rod_t *P, const double *hist, multi_t *W, int *evals)
{
    const int M = W->M, n = W->n;
    const double L = P->L;
    double yp[NY], end[NY], res[6], mis[18], d[18];
    memset(W->J, 0, (size_t)n * n * sizeof(double));
    for (int j = 0; j < M; j++) {
        const int width = j == 0 ? 6 : 18, col0 = j == 0 ? 0 : 6 + 18 * (j - 1);
        const int row = 18 * j, nrow = j < M - 1 ? 18 : 6;
        const double *st = W->starts + (size_t)j * NY;
        for (int c = 0; c < width; c++) {
            double h;
            if (j == 0) {
                double gg[6];
                memcpy(gg, st + Y_N, sizeof gg);
                h = 1e-7 * (fabs(gg[c]) + 1e-2 * (c < 3 ? 1.0 : L));
                gg[c] += h;
                ms_base(gg, yp);
            } else {
                /* scales: r ~ L, rotation 1, n 1, m L, q and w 1 */
                const double scale = (c < 3 || (c >= 9 && c < 12)) ? L : 1.0;
                const double val = c < 3 ? fabs(st[c]) : c >= 6 ? fabs(st[Y_N + c - 6]) : 0.0;
                h = 1e-7 * (val + 1e-2 * scale);
                memset(d, 0, sizeof d);
                d[c] = h;
                ms_perturb(st, d, yp);
                ms_mismatch(yp, W->ends + (size_t)(j - 1) * NY, mis); /* its own continuity equation */
                for (int i = 0; i < 18; i++) W->J[(size_t)(18 * (j - 1) + i) * n + col0 + c] = (mis[i] - W->F[18 * (j - 1) + i]) / h;
            }
            if (ms_segment(P, hist, W, j, yp, end, res, evals)) return 1;
            if (j < M - 1) ms_mismatch(W->starts + (size_t)(j + 1) * NY, end, mis);
            else memcpy(mis, res, sizeof res);
            for (int i = 0; i < nrow; i++) W->J[(size_t)(row + i) * n + col0 + c] = (mis[i] - W->F[row + i]) / h;
        }
    }
    return 0;
}

/* Dense solve A x = b (n x n, row-major) by Gaussian elimination with partial pivoting in the work A (copied). */
static int solve_dense(int n, const double *Ain, const double *b, double *A, double *x)
{
    memcpy(A, Ain, (size_t)n * n * sizeof(double));
    memcpy(x, b, (size_t)n * sizeof(double));
    for (int col = 0; col < n; col++) {
        int piv = col;
        double best = fabs(A[(size_t)col * n + col]);
        for (int r = col + 1; r < n; r++)
            if (fabs(A[(size_t)r * n + col]) > best) { best = fabs(A[(size_t)r * n + col]); piv = r; }
        if (!(best > 0.0) || !isfinite(best)) return 1;
        if (piv != col) {
            for (int j = 0; j < n; j++) {
                double t = A[(size_t)col * n + j]; A[(size_t)col * n + j] = A[(size_t)piv * n + j]; A[(size_t)piv * n + j] = t;
            }
            double t = x[col]; x[col] = x[piv]; x[piv] = t;
        }
        const double inv = 1.0 / A[(size_t)col * n + col];
        for (int r = col + 1; r < n; r++) {
            const double f = A[(size_t)r * n + col] * inv;
            if (f == 0.0) continue;
            for (int j = col; j < n; j++) A[(size_t)r * n + j] -= f * A[(size_t)col * n + j];
            x[r] -= f * x[col];
        }
    }
    for (int r = n - 1; r >= 0; r--) {
        double s = x[r];
        for (int j = r + 1; j < n; j++) s -= A[(size_t)r * n + j] * x[j];
        x[r] = s / A[(size_t)r * n + r];
        if (!isfinite(x[r])) return 1;
    }
    return 0;
}

static int ms_converged(const multi_t *W, const double *F)
{
    const int M = W->M;
    for (int i = 0; i < 18 * (M - 1); i++)
        if (!(fabs(F[i]) <= W->tol)) return 0;
    double s = 0.0;
    for (int i = 0; i < 6; i++) s += F[18 * (M - 1) + i] * F[18 * (M - 1) + i];
    return sqrt(s) <= W->tol;
}

static double normn(int n, const double *x)
{
    double s = 0.0;
    for (int i = 0; i < n; i++) s += x[i] * x[i];
    return sqrt(s);
}

/*
 * Solve one step by multiple shooting from g (n(0), m(0)) and the node states guess ((N+1) x NY) at the
 * inner boundaries. On return g holds n(0), m(0) and Y, S the state (as sa_solve fills them). Returns
 * as sa_solve: 0 converged (every continuity residual and the tip residual within tol), 1 iteration
 * limit, 2 stalled, 3 non-finite integration, 4 converged with a stretch v3 <= 0.
 */
int sa_multiple(const rod_t *P, const double *hist, double *g, const double *guess, multi_t *W, double *Y, double *S)
{
    const int M = W->M, n = W->n;
    double *A = W->tmp, *dx = A + (size_t)n * n, *Fn = dx + n, *negF = Fn + n;
    double *trial = negF + n, *ends_n = trial + (size_t)M * NY;
    int evals = 0, jacs = 0, it = 0, status = 1, fresh = 0;
    solve_info_t *info = &W->info;
    info->overflows = 0;
    info->min_stretch = NAN;
    info->stretch_row = 0;
    ms_base(g, W->starts);
    for (int j = 1; j < M; j++) memcpy(W->starts + (size_t)j * NY, guess + (size_t)W->b[j] * NY, NY * sizeof(double));
    if (ms_residual(P, hist, W, W->starts, W->ends, W->F, &evals)) {
        info->iterations = 0; info->residual = INFINITY; info->evaluations = evals; info->jacobians = 0;
        info->overflows = 1;
        return 3;
    }
    double f = normn(n, W->F);
    while (!ms_converged(W, W->F)) {
        if (it >= W->maxit) { status = 1; goto done; }
        if (!W->jac_ok) {
            if (ms_jacobian(P, hist, W, &evals)) { info->overflows++; status = 3; goto done; }
            jacs++;
            W->jac_ok = 1;
            fresh = 1;
        }
        for (int i = 0; i < n; i++) negF[i] = -W->F[i];
        if (solve_dense(n, W->J, negF, A, dx)) {
            if (fresh) { status = 3; goto done; }
            W->jac_ok = 0;
            continue;
        }
        double lam = 1.0, fn = INFINITY;
        int accepted = 0;
        for (int ls = 0; ls < 12; ls++) { /* Armijo backtracking on |F| */
            double gg[6];
            for (int i = 0; i < 6; i++) gg[i] = W->starts[Y_N + i] + lam * dx[i];
            ms_base(gg, trial);
            for (int j = 1; j < M; j++) {
                double d[18];
                for (int i = 0; i < 18; i++) d[i] = lam * dx[6 + 18 * (j - 1) + i];
                ms_perturb(W->starts + (size_t)j * NY, d, trial + (size_t)j * NY);
            }
            int bad = ms_residual(P, hist, W, trial, ends_n, Fn, &evals);
            info->overflows += bad;
            fn = bad ? INFINITY : normn(n, Fn);
            if (fn <= (1.0 - 1e-4 * lam) * f) { accepted = 1; break; }
            lam *= 0.5;
        }
        it++;
        if (!accepted) {
            if (fresh) { status = 2; goto done; }
            W->jac_ok = 0; /* stale Jacobian: refresh and retry */
            continue;
        }
        int slow = fn > 0.3 * f;
        memcpy(W->starts, trial, (size_t)M * NY * sizeof(double));
        memcpy(W->ends, ends_n, (size_t)M * NY * sizeof(double));
        memcpy(W->F, Fn, (size_t)n * sizeof(double));
        f = fn;
        fresh = 0;
        if (slow) W->jac_ok = 0;
    }
    status = 0;
done:
    for (int j = 0; j < M; j++) { /* the state of the last accepted iterate, as single shooting reports it */
        double yend[NY], res[6];
        memcpy(yend, W->starts + (size_t)j * NY, sizeof yend);
        advance(P, hist, yend, W->b[j], W->b[j + 1], Y, S, res);
    }
    memcpy(g, W->starts + Y_N, 6 * sizeof(double));
    info->iterations = it;
    info->residual = normn(6, W->F + 18 * (M - 1));
    info->evaluations = evals;
    info->jacobians = jacs;
    info->min_stretch = sa_min_stretch(P->N, S, &info->stretch_row);
    if (status == 0 && !(info->min_stretch > 0.0)) status = 4;
    return status;
}

/* Layout of every structure shared with Python: (name, value) pairs, sizes and field offsets in bytes,
   so that kernel.py can check its mirrors at load. Returns the number of entries; fills at most cap. */
#define LAYOUT(T, F) {#T "." #F, (long)offsetof(T, F)}
static const struct { const char *name; long value; } layout[] = {
    {"NY", NY}, {"NS", NS}, {"NH", NH}, {"NG", NG},
    {"rod_t", (long)sizeof(rod_t)}, LAYOUT(rod_t, N), LAYOUT(rod_t, L), LAYOUT(rod_t, rhoA), LAYOUT(rod_t, rhoJ),
    LAYOUT(rod_t, Kl), LAYOUT(rod_t, Vl), LAYOUT(rod_t, Kt), LAYOUT(rod_t, Vt), LAYOUT(rod_t, G), LAYOUT(rod_t, F),
    LAYOUT(rod_t, p), LAYOUT(rod_t, mt), LAYOUT(rod_t, Jt), LAYOUT(rod_t, Fdis), LAYOUT(rod_t, Mdis),
    LAYOUT(rod_t, dis_body), LAYOUT(rod_t, c0),
    {"node_t", (long)sizeof(node_t)}, LAYOUT(node_t, r), LAYOUT(node_t, R), LAYOUT(node_t, n), LAYOUT(node_t, m),
    LAYOUT(node_t, q), LAYOUT(node_t, w),
    {"stage_t", (long)sizeof(stage_t)}, LAYOUT(stage_t, v), LAYOUT(stage_t, u), LAYOUT(stage_t, q),
    LAYOUT(stage_t, w),
    {"solve_info_t", (long)sizeof(solve_info_t)}, LAYOUT(solve_info_t, iterations),
    LAYOUT(solve_info_t, evaluations), LAYOUT(solve_info_t, jacobians), LAYOUT(solve_info_t, stretch_row), LAYOUT(solve_info_t, overflows),
    LAYOUT(solve_info_t, residual), LAYOUT(solve_info_t, min_stretch),
    {"bdf_t", (long)sizeof(bdf_t)}, LAYOUT(bdf_t, c0), LAYOUT(bdf_t, c1), LAYOUT(bdf_t, c2), LAYOUT(bdf_t, d1),
    {"step_t", (long)sizeof(step_t)}, LAYOUT(step_t, y1), LAYOUT(step_t, y2), LAYOUT(step_t, yd1),
    LAYOUT(step_t, offset), LAYOUT(step_t, hist), LAYOUT(step_t, gh), LAYOUT(step_t, rh), LAYOUT(step_t, J),
    LAYOUT(step_t, Y), LAYOUT(step_t, S), LAYOUT(step_t, coef), LAYOUT(step_t, tol), LAYOUT(step_t, maxit),
    LAYOUT(step_t, jac_ok), LAYOUT(step_t, order), LAYOUT(step_t, varied), LAYOUT(step_t, area), LAYOUT(step_t, status), LAYOUT(step_t, info),
    {"multi_t", (long)sizeof(multi_t)}, LAYOUT(multi_t, M), LAYOUT(multi_t, n), LAYOUT(multi_t, b),
    LAYOUT(multi_t, starts), LAYOUT(multi_t, ends), LAYOUT(multi_t, F), LAYOUT(multi_t, J), LAYOUT(multi_t, tmp),
    LAYOUT(multi_t, tol), LAYOUT(multi_t, maxit), LAYOUT(multi_t, jac_ok), LAYOUT(multi_t, info),
};

int sa_layout(const char **names, long *values, int cap)
{
    const int n = (int)(sizeof layout / sizeof layout[0]);
    for (int i = 0; i < n && i < cap; i++) {
        names[i] = layout[i].name;
        values[i] = layout[i].value;
    }
    return n;
}

/*
 * The extension module: two direct Python entries, the common step and the tip measurement (py_tip below); every
 * other entry point is called through ctypes. step(rod_address, work_address, pressures) -> status: a METH_FASTCALL
 * call costs about a tenth of a ctypes call, which is most of the Python around a step that needs no Newton
 * iteration (docs/engine.md, "Speed"). The addresses are of a rod_t and a step_t that kernel.StepWork and rod.py keep
 * alive; the GIL is released during the step as ctypes does.
 */
static PyObject *py_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "step(rod_address, work_address, pressures) takes 3 arguments");
        return NULL;
    }
    rod_t *P = (rod_t *)PyLong_AsVoidPtr(args[0]);
    if (P == NULL && PyErr_Occurred()) return NULL;
    step_t *W = (step_t *)PyLong_AsVoidPtr(args[1]);
    if (W == NULL && PyErr_Occurred()) return NULL;
    if (P == NULL || W == NULL) {
        PyErr_SetString(PyExc_ValueError, "step: null address");
        return NULL;
    }
    /* the step's chamber pressures (a tuple of 3 floats, Pa): F_i = P_i A_i, eq. 5 (rod.py _set_inputs for
       the other paths); a non-finite one is refused before anything is written */
    PyObject *p = args[2];
    double pi[3];
    int ok = PyTuple_Check(p) && PyTuple_GET_SIZE(p) == 3;
    for (int i = 0; ok && i < 3; i++) {
        PyObject *x = PyTuple_GET_ITEM(p, i);
        ok = PyFloat_CheckExact(x) && isfinite(pi[i] = PyFloat_AS_DOUBLE(x));
    }
    if (!ok) {
        PyErr_Format(PyExc_ValueError, "pressure must be 3 finite values (Pa), got %R", p);
        return NULL;
    }
    for (int i = 0; i < 3; i++) P->F[i] = pi[i] * W->area;
    int status;
    Py_BEGIN_ALLOW_THREADS
    status = sa_step(P, W);
    Py_END_ALLOW_THREADS
    return PyLong_FromLong(status);
}

/* tip(Y, out): what is measured of the tip (arm_tip: R(L) as a quaternion, R(L) q(L), R(L) omega(L)) from the last
   row of the node rows Y (C-contiguous float64, node_t rows) into out (10 writable float64). Through METH_FASTCALL and
   the buffer protocol: once per step in the closed loop. */
static PyObject *py_tip(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "tip(Y, out) takes 2 arguments");
        return NULL;
    }
    Py_buffer y, o;
    if (PyObject_GetBuffer(args[0], &y, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) return NULL;
    if (PyObject_GetBuffer(args[1], &o, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0) {
        PyBuffer_Release(&y);
        return NULL;
    }
    Py_ssize_t n = y.len / (Py_ssize_t)sizeof(double);
    int ok = y.itemsize == sizeof(double) && o.itemsize == sizeof(double) && strcmp(y.format, "d") == 0
             && strcmp(o.format, "d") == 0 && o.len >= 10 * (Py_ssize_t)sizeof(double) && n >= NY && n % NY == 0;
    if (ok) {
        const node_t *tip = (const node_t *)((const double *)y.buf + (n - NY));
        arm_tip(tip->R, tip->q, tip->w, (double *)o.buf);
    }
    PyBuffer_Release(&y);
    PyBuffer_Release(&o);
    if (!ok) {
        PyErr_SetString(PyExc_ValueError, "tip: Y must be float64 node rows, out 10 float64");
        return NULL;
    }
    Py_RETURN_NONE;
}

static PyMethodDef kernel_methods[] = {
    {"step", (PyCFunction)(void (*)(void))py_step, METH_FASTCALL,
     "step(rod_address, work_address) -> int: one compiled step (sa_step); 0 when taken."},
    {"tip", (PyCFunction)(void (*)(void))py_tip, METH_FASTCALL,
     "tip(Y, out): the tip's quaternion, velocity and angular velocity (arm_tip) of the node rows Y into out."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef kernel_module = {PyModuleDef_HEAD_INIT, "_kernel",
                                           "C kernel of the rod model (ctypes, and step() for the common step).",
                                           -1, kernel_methods};

PyMODINIT_FUNC PyInit__kernel(void) { return PyModule_Create(&kernel_module); }
