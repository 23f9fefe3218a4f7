/*
 * arm/rotations.py's compiled backing: the functions of rotations.h on numpy buffers, through METH_FASTCALL.
 * Each takes C-contiguous float64 buffers, the input first and the output (written) last; rotations.py makes
 * the fresh arrays. Compiled with -ffp-contract=off like the controller's kernel (setup.py), so the results
 * carry the bits of the model's and the controller's (rotations.h).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <string.h>

#include "rotations.h"

/* obj as a C-contiguous float64 buffer (writable if asked) of a multiple of `unit` doubles; its count in *n.
   -1: an error set, nothing to release. */
static int get_doubles(PyObject *obj, Py_buffer *b, int writable, Py_ssize_t unit, Py_ssize_t *n) {
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, b, flags) < 0) return -1;
    *n = b->len / (Py_ssize_t)sizeof(double);
    if (b->itemsize != sizeof(double) || b->format == NULL || strcmp(b->format, "d") != 0 || *n % unit != 0) {
        PyBuffer_Release(b);
        PyErr_SetString(PyExc_ValueError, "rotations: expected C-contiguous float64 values");
        return -1;
    }
    return 0;
}

/* The input (in_unit doubles per item) and output (out_unit per item) buffers of a call with the same number of
   items in both; *count the items. -1: an error set, nothing to release. */
static int in_out(PyObject *const *args, Py_ssize_t nargs, const char *usage, Py_ssize_t in_unit, Py_ssize_t out_unit,
                  Py_buffer *in, Py_buffer *out, Py_ssize_t *count) {
    Py_ssize_t n_in, n_out;
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, usage);
        return -1;
    }
    if (get_doubles(args[0], in, 0, in_unit, &n_in) < 0) return -1;
    if (get_doubles(args[1], out, 1, out_unit, &n_out) < 0) {
        PyBuffer_Release(in);
        return -1;
    }
    if (n_in / in_unit != n_out / out_unit) {
        PyBuffer_Release(in);
        PyBuffer_Release(out);
        PyErr_SetString(PyExc_ValueError, usage);
        return -1;
    }
    *count = n_in / in_unit;
    return 0;
}

static PyObject *py_rotation_vector(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    Py_buffer in, out;
    Py_ssize_t n;
    if (in_out(args, nargs, "rotation_vector(R (9 values), out (3))", 9, 3, &in, &out, &n) < 0) return NULL;
    if (n == 1) arm_rotation_vector((const double *)in.buf, (double *)out.buf);
    PyBuffer_Release(&in);
    PyBuffer_Release(&out);
    if (n != 1) {
        PyErr_SetString(PyExc_ValueError, "rotation_vector: one matrix");
        return NULL;
    }
    Py_RETURN_NONE;
}

static PyObject *py_quaternion_to_matrix(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    Py_buffer in, out;
    Py_ssize_t n;
    if (in_out(args, nargs, "quaternion_to_matrix(q (4 values), out (9))", 4, 9, &in, &out, &n) < 0) return NULL;
    if (n == 1) arm_quaternion_to_matrix((const double *)in.buf, (double *)out.buf);
    PyBuffer_Release(&in);
    PyBuffer_Release(&out);
    if (n != 1) {
        PyErr_SetString(PyExc_ValueError, "quaternion_to_matrix: one quaternion");
        return NULL;
    }
    Py_RETURN_NONE;
}

static PyObject *py_matrices_to_quaternions(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    Py_buffer in, out;
    Py_ssize_t n;
    if (in_out(args, nargs, "matrices_to_quaternions(R (9 n values), out (4 n))", 9, 4, &in, &out, &n) < 0)
        return NULL;
    arm_matrices_to_quaternions((const double *)in.buf, (long)n, (double *)out.buf);
    PyBuffer_Release(&in);
    PyBuffer_Release(&out);
    Py_RETURN_NONE;
}

static PyMethodDef rotations_methods[] = {
    {"rotation_vector", (PyCFunction)(void (*)(void))py_rotation_vector, METH_FASTCALL,
     "rotation_vector(R, out): the rotation vector (log map) of one row-major matrix into out."},
    {"quaternion_to_matrix", (PyCFunction)(void (*)(void))py_quaternion_to_matrix, METH_FASTCALL,
     "quaternion_to_matrix(q, out): the row-major matrix of one quaternion [x, y, z, w] (normalised) into out."},
    {"matrices_to_quaternions", (PyCFunction)(void (*)(void))py_matrices_to_quaternions, METH_FASTCALL,
     "matrices_to_quaternions(R, out): the unit quaternions [x, y, z, w] (w >= 0) of n matrices into out."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef rotations_module = {PyModuleDef_HEAD_INIT, "_rotations",
                                              "The arm's rotations in C (rotations.h).", -1, rotations_methods};

PyMODINIT_FUNC PyInit__rotations(void) { return PyModule_Create(&rotations_module); }
