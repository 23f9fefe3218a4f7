/*
 * The arm's rotations and tip measurement in C, written once: included by the model's kernel
 * (model/_kernel.c), the controller's (control/_smc.c) and arm/_rotations.c (arm/rotations.py's backing),
 * so that the tip pose, the backbone's poses and the controller's inputs carry the same bits.
 *
 * Rounding: every includer compiles without floating-point contraction (-std=c99 or -ffp-contract=off), so
 * each product and sum rounds as written; the dot products and 3x3 matrix-vector products use fma() in the
 * order numpy's OpenBLAS kernels use on x86-64, so the results equal numpy's to the last bit
 * (docs/closed-loop-speed.md). Matrices are row-major; quaternions are [x, y, z, w] (ROS order).
 */
#ifndef SOFTARM_ARM_ROTATIONS_H
#define SOFTARM_ARM_ROTATIONS_H

#include <math.h>

#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif

/* numpy's a @ b for 3-vectors (OpenBLAS ddot) */
static inline double arm_dot3(const double *a, const double *b) {
    return fma(a[2], b[2], fma(a[1], b[1], a[0] * b[0]));
}

/* numpy's M @ x for a C-contiguous 3x3 M (OpenBLAS dgemv) */
static inline void arm_mat_vec(const double *M, const double *x, double *y) {
    for (int i = 0; i < 3; i++) {
        const double *a = M + 3 * i;
        y[i] = fma(a[2], x[2], fma(a[0], x[0], a[1] * x[1]));
    }
}

/* numpy's M.T @ x: column i of M dotted with x */
static inline void arm_mat_t_vec(const double *M, const double *x, double *y) {
    for (int i = 0; i < 3; i++) y[i] = fma(M[6 + i], x[2], fma(M[3 + i], x[1], M[i] * x[0]));
}

static inline double arm_py_max(double a, double b) { return b > a ? b : a; } /* Python's max(a, b) */
static inline double arm_py_min(double a, double b) { return b < a ? b : a; } /* Python's min(a, b) */

/* Rotation vector (axis x angle) of a rotation matrix: the log map. */
static inline void arm_rotation_vector(const double *R, double *out) {
    double cos_a = arm_py_max(-1.0, arm_py_min(1.0, 0.5 * (R[0] + R[4] + R[8] - 1.0)));
    double angle = acos(cos_a);
    double skew[3] = {R[7] - R[5], R[2] - R[6], R[3] - R[1]};
    if (angle < 1e-6) {
        for (int i = 0; i < 3; i++) out[i] = 0.5 * skew[i];
        return;
    }
    if (angle > M_PI - 1e-6) { /* near pi: the axis from the symmetric part */
        int k = 0;
        if (R[4] > R[0]) k = 1;
        if (R[8] > R[4 * k]) k = 2;
        double d = sqrt(arm_py_max(2.0 * (1.0 + R[4 * k]), 1e-300)), axis[3];
        for (int i = 0; i < 3; i++) axis[i] = (R[3 * i + k] + (i == k ? 1.0 : 0.0)) / d;
        double norm = sqrt(arm_dot3(axis, axis));
        for (int i = 0; i < 3; i++) out[i] = angle * axis[i] / norm;
        return;
    }
    double f = angle / (2.0 * sin(angle));
    for (int i = 0; i < 3; i++) out[i] = f * skew[i];
}

/* Rotation matrix of a quaternion [x, y, z, w], normalised first. */
static inline void arm_quaternion_to_matrix(const double *q, double *R) {
    double x = q[0], y = q[1], z = q[2], w = q[3];
    double n = sqrt(x * x + y * y + z * z + w * w);
    x = x / n, y = y / n, z = z / n, w = w / n;
    R[0] = 1 - 2 * (y * y + z * z), R[1] = 2 * (x * y - z * w), R[2] = 2 * (x * z + y * w);
    R[3] = 2 * (x * y + z * w), R[4] = 1 - 2 * (x * x + z * z), R[5] = 2 * (y * z - x * w);
    R[6] = 2 * (x * z - y * w), R[7] = 2 * (y * z + x * w), R[8] = 1 - 2 * (x * x + y * y);
}

/* Unit quaternion [x, y, z, w] (w >= 0) of a rotation matrix: Shepperd's method (the largest of the four squared
   components first, so that nothing is divided by a small number). */
static inline void arm_matrix_to_quaternion(const double *R, double *out) {
    double r00 = R[0], r01 = R[1], r02 = R[2], r10 = R[3], r11 = R[4], r12 = R[5], r20 = R[6], r21 = R[7], r22 = R[8];
    double tr = r00 + r11 + r22, s, x, y, z, w;
    if (tr > 0.0) {
        s = 2.0 * sqrt(tr + 1.0);
        x = (r21 - r12) / s, y = (r02 - r20) / s, z = (r10 - r01) / s, w = 0.25 * s;
    } else if (r00 > r11 && r00 > r22) {
        s = 2.0 * sqrt(1.0 + r00 - r11 - r22);
        x = 0.25 * s, y = (r01 + r10) / s, z = (r02 + r20) / s, w = (r21 - r12) / s;
    } else if (r11 > r22) {
        s = 2.0 * sqrt(1.0 + r11 - r00 - r22);
        x = (r01 + r10) / s, y = 0.25 * s, z = (r12 + r21) / s, w = (r02 - r20) / s;
    } else {
        s = 2.0 * sqrt(1.0 + r22 - r00 - r11);
        x = (r02 + r20) / s, y = (r12 + r21) / s, z = 0.25 * s, w = (r10 - r01) / s;
    }
    if (w < 0.0) x = -x, y = -y, z = -z, w = -w;
    double n = sqrt(x * x + y * y + z * z + w * w);
    out[0] = x / n, out[1] = y / n, out[2] = z / n, out[3] = w / n;
}

/* The quaternions of n rotation matrices (R: 9 n values, out: 4 n). */
static inline void arm_matrices_to_quaternions(const double *R, long n, double *out) {
    for (long i = 0; i < n; i++) arm_matrix_to_quaternion(R + 9 * i, out + 4 * i);
}

/* What is measured of the tip, from the tip section's R, q and omega (q, omega body frame): R as a quaternion,
   the base-frame velocity R q and angular velocity R omega; out: 10 values. */
static inline void arm_tip(const double *R, const double *q, const double *w, double *out) {
    arm_matrix_to_quaternion(R, out);
    arm_mat_vec(R, q, out + 4);
    arm_mat_vec(R, w, out + 7);
}

#endif
