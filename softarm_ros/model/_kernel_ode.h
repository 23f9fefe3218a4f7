/*
 * The spatial ODE of the rod and one Heun step of it (docs/model.md "The equations"), written once for an
 * element type T: _kernel.c includes this file twice, for T = double (every integration: NAME(f) = f) and for
 * T = two doubles in an SSE2 vector (the finite-difference Jacobian's perturbed integrations two at a time,
 * lane by lane the same operations in the same order, so its columns are bit-identical to the scalar ones;
 * NAME(f) = f_v2). The includer defines T, NAME, SPLAT (a double in every lane), LANES and LANE (one lane, an
 * lvalue). No include guard: it is meant to be included once per type.
 */

static inline void NAME(cross)(const T *a, const T *b, T *c)
{
    c[0] = a[1] * b[2] - a[2] * b[1];
    c[1] = a[2] * b[0] - a[0] * b[2];
    c[2] = a[0] * b[1] - a[1] * b[0];
}

static inline void NAME(matvec)(const T *R, const T *x, T *y)
{
    y[0] = R[0] * x[0] + R[1] * x[1] + R[2] * x[2];
    y[1] = R[3] * x[0] + R[4] * x[1] + R[5] * x[2];
    y[2] = R[6] * x[0] + R[7] * x[1] + R[8] * x[2];
}

static inline void NAME(matTvec)(const T *R, const T *x, T *y)
{
    y[0] = R[0] * x[0] + R[3] * x[1] + R[6] * x[2];
    y[1] = R[1] * x[0] + R[4] * x[1] + R[7] * x[2];
    y[2] = R[2] * x[0] + R[5] * x[1] + R[8] * x[2];
}

/* a = sin th / th and b = (1 - cos th) / th^2 from x = th^2 < 0.04 by their Taylor series to th^10 (truncation
   < 1e-18, below round-off; no sin/cos calls, which were a quarter of an integration's time), evaluated by
   Estrin's scheme: the integration is latency-bound and Estrin's chain is shorter than Horner's (4 % faster). */
static inline void NAME(small_angle)(T x, T *a, T *b)
{
    const T x2 = x * x, x4 = x2 * x2;
    *a = (1.0 - x * (1.0 / 6.0)) + x2 * ((1.0 / 120.0) - x * (1.0 / 5040.0)) +
         x4 * ((1.0 / 362880.0) - x * (1.0 / 39916800.0));
    *b = (0.5 - x * (1.0 / 24.0)) + x2 * ((1.0 / 720.0) - x * (1.0 / 40320.0)) +
         x4 * ((1.0 / 3628800.0) - x * (1.0 / 479001600.0));
}

/* out = R exp(hat(phi)) by Rodrigues' formula, exp(K) = I + a K + b K^2, a = sin th / th, b = (1 - cos th) / th^2.
   Row by row: a row r of R K is r x phi, of R K^2 (r x phi) x phi. Below th^2 = 0.04 (every step of a resolved
   rod) a and b come from small_angle(). */
HOT void NAME(rot_step)(const T *R, const T *phi, T *out)
{
    const T th2 = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2];
    T a, b;
    int small = 1;
    for (int l = 0; l < LANES; l++) small &= LANE(th2, l) < 0.04;
    if (small) {
        NAME(small_angle)(th2, &a, &b);
    } else {
        for (int l = 0; l < LANES; l++) {
            const double x = LANE(th2, l);
            double al, bl;
            if (x < 0.04) {
                small_angle(x, &al, &bl); /* the scalar instance, included first */
            } else {
                const double th = sqrt(x);
                al = sin(th) / th;
                bl = (1.0 - cos(th)) / x;
            }
            LANE(a, l) = al;
            LANE(b, l) = bl;
        }
    }
    for (int i = 0; i < 3; i++) {
        const T *r = R + 3 * i;
        T c[3], cc[3];
        NAME(cross)(r, phi, c);
        NAME(cross)(c, phi, cc);
        for (int j = 0; j < 3; j++) out[3 * i + j] = r[j] + a * c[j] + b * cc[j];
    }
}

/*
 * The spatial ODE at one node: y' = f(y) given the node's BDF-alpha history h.
 * Writes dy (the derivative of r, n, m, q, w; the R slot is unused) and z = (v, u, q, w).
 */
HOT void NAME(rhs)(const rod_t *P, const node_ctx_t *C, const T *y, const double *h, T *dy, T *z)
{
    const T *R = y + Y_R, *n = y + Y_N, *m = y + Y_M, *q = y + Y_Q, *w = y + Y_W;
    const double *vh = h, *uh = h + 3, *qh = h + 6, *wh = h + 9;
    const double c0 = P->c0;
    T nb[3], mb[3], v[3], u[3], vt[3], ut[3], qt[3], wt[3];
    NAME(matTvec)(R, n, nb);
    NAME(matTvec)(R, m, mb);
    /* Kelvin-Voigt law solved for the strains (eq. 11-12 with v_t = c0 v + v_h):
       R^T n = K_l (v - v*) + V_l v_t,  R^T m = K_t u + V_t u_t   (v* = e3, u* = 0) */
    const double vstar[3] = {0.0, 0.0, 1.0};
    for (int i = 0; i < 3; i++) {
        v[i] = (nb[i] + P->Kl[i] * vstar[i] - P->Vl[i] * vh[i]) * C->iKl[i];
        u[i] = (mb[i] - P->Vt[i] * uh[i]) * C->iKt[i];
        vt[i] = c0 * v[i] + vh[i];
        ut[i] = c0 * u[i] + uh[i];
        qt[i] = c0 * q[i] + qh[i];
        wt[i] = c0 * w[i] + wh[i];
    }
    T *dr = dy, *dn = dy + Y_N, *dm = dy + Y_M, *dq = dy + Y_Q, *dw = dy + Y_W;
    T t1[3], t2[3], t3[3];
    /* r' = R v */
    NAME(matvec)(R, v, dr);
    /* q' = v_t - u x q + w x v   (compatibility, docs/model.md; eq. 3b/13 printed signs are wrong) */
    NAME(cross)(u, q, t1);
    NAME(cross)(w, v, t2);
    for (int i = 0; i < 3; i++) dq[i] = vt[i] - t1[i] + t2[i];
    /* w' = u_t - u x w   (compatibility, docs/model.md; eq. 3a/13 erratum) */
    NAME(cross)(u, w, t1);
    for (int i = 0; i < 3; i++) dw[i] = ut[i] - t1[i];
    /* n' = rhoA R (w x q + q_t) - rhoA G - f_p,   f_p = -(sum F_i) R (u x e3)   (eq. 7-8, 13) */
    const double Fsum = C->Fsum;
    NAME(cross)(w, q, t1);
    const T uxe3[3] = {u[1], -u[0], SPLAT(0.0)};
    for (int i = 0; i < 3; i++) t2[i] = P->rhoA * (t1[i] + qt[i]) + Fsum * uxe3[i];
    NAME(matvec)(R, t2, t3);
    for (int i = 0; i < 3; i++) dn[i] = t3[i] - P->rhoA * P->G[i];
    /* m' = R(rhoJ w_t + w x rhoJ w) - r' x n - l_p   (eq. 7, 9, 13; no "r x rhoA G" term: erratum)
       with -l_p = sum F_i R[(v + u x p_i) x e3 + p_i x (u x e3)] = R[(sum F_i) v x e3 + u x M_p]
       (Jacobi identity: (u x p) x e3 + p x (u x e3) = u x (p x e3)) */
    const T Jw[3] = {P->rhoJ[0] * w[0], P->rhoJ[1] * w[1], P->rhoJ[2] * w[2]};
    const T Mp[3] = {SPLAT(C->Mp[0]), SPLAT(C->Mp[1]), SPLAT(C->Mp[2])};
    NAME(cross)(w, Jw, t1);
    const T vxe3[3] = {v[1], -v[0], SPLAT(0.0)};
    NAME(cross)(u, Mp, t2);
    for (int i = 0; i < 3; i++) t3[i] = P->rhoJ[i] * wt[i] + t1[i] + Fsum * vxe3[i] + t2[i];
    T a[3];
    NAME(matvec)(R, t3, a);
    NAME(cross)(dr, n, t1);
    for (int i = 0; i < 3; i++) dm[i] = a[i] - t1[i];
    for (int i = 0; i < 3; i++) {
        z[i] = v[i];
        z[3 + i] = u[i];
        z[6 + i] = q[i];
        z[9 + i] = w[i];
    }
}

/* One Heun step (explicit trapezoid; its Lie-group form for R, see _kernel.c) from the state cur at node k to
   nxt at node k + 1 (nxt != cur), with the histories hk of the node and hp of its predicted point; z1 and z2
   receive the values (v, u, q, w) at the node and at the predicted point. */
HOT void NAME(heun)(const rod_t *P, const node_ctx_t *C, double ds, const T *cur, const double *hk, const double *hp,
                    T *z1, T *z2, T *nxt)
{
    T yp[NY], d1[NY], d2[NY], phi[3];
    NAME(rhs)(P, C, cur, hk, d1, z1);
    /* predictor */
    for (int i = 0; i < Y_R; i++) yp[i] = cur[i] + ds * d1[i];
    for (int i = Y_N; i < NY; i++) yp[i] = cur[i] + ds * d1[i];
    for (int i = 0; i < 3; i++) phi[i] = ds * z1[3 + i];
    NAME(rot_step)(cur + Y_R, phi, yp + Y_R);
    NAME(rhs)(P, C, yp, hp, d2, z2);
    /* corrector (trapezoid) */
    for (int i = 0; i < Y_R; i++) nxt[i] = cur[i] + 0.5 * ds * (d1[i] + d2[i]);
    for (int i = Y_N; i < NY; i++) nxt[i] = cur[i] + 0.5 * ds * (d1[i] + d2[i]);
    for (int i = 0; i < 3; i++) phi[i] = 0.5 * ds * (z1[3 + i] + z2[3 + i]);
    NAME(rot_step)(cur + Y_R, phi, nxt + Y_R);
}

/* Tip boundary residual (docs/model.md "Boundary conditions"): integrated n(L), m(L) minus
   n(L) = R_L sum F_i e3 + m_t G + F_dis - m_t R_L (q_t + w x q)
   m(L) = R_L sum p_i x F_i e3 + M_dis - R_L (J_t w_t + w x J_t w)          (eq. 17 corrected) */
static void NAME(tip_residual)(const rod_t *P, const T *yL, const double *hL, T *res)
{
    const T *R = yL + Y_R, *n = yL + Y_N, *m = yL + Y_M, *q = yL + Y_Q, *w = yL + Y_W;
    const double *qh = hL + 6, *wh = hL + 9;
    const double c0 = P->c0;
    double Mp[3], Fd[3], Md[3];
    T t1[3], t2[3], Fb[3], Mb[3];
    pressure_couple(P, Mp);
    T qt[3], wt[3], Jw[3];
    for (int i = 0; i < 3; i++) {
        qt[i] = c0 * q[i] + qh[i];
        wt[i] = c0 * w[i] + wh[i];
        Jw[i] = P->Jt[i] * w[i];
    }
    NAME(cross)(w, q, t1);
    NAME(cross)(w, Jw, t2);
    for (int i = 0; i < 3; i++) {
        Fb[i] = -P->mt * (qt[i] + t1[i]);
        Mb[i] = Mp[i] - (P->Jt[i] * wt[i] + t2[i]);
    }
    Fb[2] += P->F[0] + P->F[1] + P->F[2];
    if (P->dis_body) {
        for (int i = 0; i < 3; i++) {
            Fb[i] += P->Fdis[i];
            Mb[i] += P->Mdis[i];
        }
        Fd[0] = Fd[1] = Fd[2] = Md[0] = Md[1] = Md[2] = 0.0;
    } else {
        memcpy(Fd, P->Fdis, sizeof Fd);
        memcpy(Md, P->Mdis, sizeof Md);
    }
    T nt[3], mtv[3];
    NAME(matvec)(R, Fb, nt);
    NAME(matvec)(R, Mb, mtv);
    for (int i = 0; i < 3; i++) {
        res[i] = n[i] - (nt[i] + P->mt * P->G[i] + Fd[i]);
        res[3 + i] = m[i] - (mtv[i] + Md[i]);
    }
}
