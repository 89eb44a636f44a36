/* Compiled step code of the envs: the geometric SE(3) controller followed by the mixer, and the observation.
 *
 * The same arithmetic as the NumPy reference ``GeometricController.__call__`` (_control.py) and
 * ``QuadrotorDynamics.thrusts_for`` (_dynamics.py):
 *
 *     F = m(−k_p(p − p_ref) − k_v(v − v_ref) + a_ref − g_W),  T = F·R e_z
 *     b3 = F/|F|,  b2 = b3 × (cos ψ, sin ψ, 0) normalized,  b1 = b2 × b3,  R_d = [b1 b2 b3]
 *     e_R = ½ vee(R_dᵀR − RᵀR_d),  τ = −k_R J e_R − k_ω J ω + ω × Jω
 *     f = clip(M⁻¹ [max(T, 0), τ], 0, f_max)
 *
 * Arrays are float64 and C-contiguous; only the buffer protocol is used (no NumPy headers).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

/* A C-contiguous buffer of ``count`` values of type ``fmt`` ("d": float64, "f": float32). */
static int get_values(PyObject *obj, Py_buffer *view, Py_ssize_t count, int writable, const char *name,
                      const char *fmt) {
    const char *type = fmt[0] == 'd' ? "float64" : "float32";
    const Py_ssize_t size = fmt[0] == 'd' ? (Py_ssize_t)sizeof(double) : (Py_ssize_t)sizeof(float);
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) != 0) {
        PyErr_Format(PyExc_TypeError, "%s: expected a C-contiguous%s %s array", name, writable ? ", writable" : "",
                     type);
        return -1;
    }
    const char *f = view->format;
    if (f[0] == '@' || f[0] == '=' || f[0] == '<') f++;
    if (strcmp(f, fmt) != 0 || view->len != count * size) {
        PyErr_Format(PyExc_TypeError, "%s: expected %zd %s values, got format %s and %zd bytes", name, count, type,
                     view->format, view->len);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

static int get_doubles(PyObject *obj, Py_buffer *view, Py_ssize_t count, int writable, const char *name) {
    return get_values(obj, view, count, writable, name, "d");
}

static double fmax0(double a, double b) { return a > b ? a : b; }

PyDoc_STRVAR(geometric_thrusts_doc,
"geometric_thrusts(out, p, v, q, w, p_ref, v_ref, a_ref, yaw_ref, params, unmix, thrust_max) -> float\n--\n\n"
"Rotor thrusts [N] into out (4,) for the state p, v (3,), q (4,, wxyz), body rates w (3,) and the\n"
"reference p_ref, v_ref, a_ref (3,) and yaw_ref [rad]. params: (9,) [mass, kp, kv, kr, kw, Jxx, Jyy, Jzz,\n"
"g_z] (g_z: gravity along W z);\n"
"unmix: (4, 4) inverse mixer; thrust_max: the actuator limit. Returns the collective thrust before mixing.");

static PyObject *geometric_thrusts(PyObject *self, PyObject *args) {
    PyObject *objs[11];
    double yaw, fmax;
    if (!PyArg_ParseTuple(args, "OOOOOOOOdOOd", &objs[0], &objs[1], &objs[2], &objs[3], &objs[4], &objs[5],
                          &objs[6], &objs[7], &yaw, &objs[8], &objs[9], &fmax))
        return NULL;
    static const char *names[10] = {"out", "p", "v", "q", "w", "p_ref", "v_ref", "a_ref", "params", "unmix"};
    static const Py_ssize_t sizes[10] = {4, 3, 3, 4, 3, 3, 3, 3, 9, 16};
    Py_buffer b[10];
    int got = 0;
    for (; got < 10; got++) {
        if (get_doubles(objs[got], &b[got], sizes[got], got == 0, names[got]) < 0) break;
    }
    if (got < 10) {
        for (int i = 0; i < got; i++) PyBuffer_Release(&b[i]);
        return NULL;
    }
    double *out = b[0].buf;
    const double *p = b[1].buf, *v = b[2].buf, *q = b[3].buf, *w = b[4].buf;
    const double *pr = b[5].buf, *vr = b[6].buf, *ar = b[7].buf, *prm = b[8].buf, *unmix = b[9].buf;
    const double m = prm[0], kp = prm[1], kv = prm[2], kr = prm[3], kw = prm[4], J[3] = {prm[5], prm[6], prm[7]};

    const double qw = q[0], qx = q[1], qy = q[2], qz = q[3];
    const double R[9] = {
        1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy),
        2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx),
        2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy),
    };
    const double g[3] = {0.0, 0.0, prm[8]};
    double F[3];
    for (int i = 0; i < 3; i++) F[i] = m * (-kp * (p[i] - pr[i]) - kv * (v[i] - vr[i]) + ar[i] - g[i]);
    const double thrust = F[0] * R[2] + F[1] * R[5] + F[2] * R[8];
    const double nf = fmax0(sqrt(F[0] * F[0] + F[1] * F[1] + F[2] * F[2]), 1e-9);
    const double b3[3] = {F[0] / nf, F[1] / nf, F[2] / nf};
    const double h[3] = {cos(yaw), sin(yaw), 0.0};
    double b2[3] = {b3[1] * h[2] - b3[2] * h[1], b3[2] * h[0] - b3[0] * h[2], b3[0] * h[1] - b3[1] * h[0]};
    const double n2 = fmax0(sqrt(b2[0] * b2[0] + b2[1] * b2[1] + b2[2] * b2[2]), 1e-9);
    for (int i = 0; i < 3; i++) b2[i] /= n2;
    const double b1[3] = {b2[1] * b3[2] - b2[2] * b3[1], b2[2] * b3[0] - b2[0] * b3[2],
                          b2[0] * b3[1] - b2[1] * b3[0]};
    const double *Rd[3] = {b1, b2, b3}; /* columns of R_d */
    double M[3][3];                      /* R_dᵀR: column i of R_d · column j of R */
    for (int i = 0; i < 3; i++) {
        for (int j = 0; j < 3; j++) M[i][j] = Rd[i][0] * R[j] + Rd[i][1] * R[3 + j] + Rd[i][2] * R[6 + j];
    }
    const double e[3] = {0.5 * (M[2][1] - M[1][2]), 0.5 * (M[0][2] - M[2][0]), 0.5 * (M[1][0] - M[0][1])};
    const double Jw[3] = {J[0] * w[0], J[1] * w[1], J[2] * w[2]};
    const double wxJw[3] = {w[1] * Jw[2] - w[2] * Jw[1], w[2] * Jw[0] - w[0] * Jw[2], w[0] * Jw[1] - w[1] * Jw[0]};
    double u[4] = {thrust > 0.0 ? thrust : 0.0, 0.0, 0.0, 0.0};
    for (int i = 0; i < 3; i++) u[1 + i] = -kr * J[i] * e[i] - kw * Jw[i] + wxJw[i];
    for (int i = 0; i < 4; i++) {
        double f = unmix[i * 4] * u[0] + unmix[i * 4 + 1] * u[1] + unmix[i * 4 + 2] * u[2] + unmix[i * 4 + 3] * u[3];
        out[i] = f < 0.0 ? 0.0 : (f > fmax ? fmax : f); /* NaN stays NaN: the env checks for it */
    }
    for (int i = 0; i < 10; i++) PyBuffer_Release(&b[i]);
    return PyFloat_FromDouble(u[0]);
}

PyDoc_STRVAR(observation_doc,
"observation(out, p, v, q, w, p_ref, v_ref, last_action, low, high) -> bool\n--\n\n"
"The envs' observation into out (19,, float32): p − p_ref, v − v_ref, the first two columns of R(q), w and\n"
"the last action (4,, float32), each rounded to float32; an entry that is not a finite number becomes 0, then\n"
"every entry is clipped to [low, high] (19,, float32). Returns whether every entry was finite.");

static PyObject *observation(PyObject *self, PyObject *args) {
    PyObject *objs[10];
    if (!PyArg_ParseTuple(args, "OOOOOOOOOO", &objs[0], &objs[1], &objs[2], &objs[3], &objs[4], &objs[5], &objs[6],
                          &objs[7], &objs[8], &objs[9]))
        return NULL;
    static const char *names[10] = {"out", "p", "v", "q", "w", "p_ref", "v_ref", "last_action", "low", "high"};
    static const Py_ssize_t sizes[10] = {19, 3, 3, 4, 3, 3, 3, 4, 19, 19};
    static const char *formats[10] = {"f", "d", "d", "d", "d", "d", "d", "f", "f", "f"};
    Py_buffer b[10];
    int got = 0;
    for (; got < 10; got++) {
        if (get_values(objs[got], &b[got], sizes[got], got == 0, names[got], formats[got]) < 0) break;
    }
    if (got < 10) {
        for (int i = 0; i < got; i++) PyBuffer_Release(&b[i]);
        return NULL;
    }
    float *out = b[0].buf;
    const double *p = b[1].buf, *v = b[2].buf, *q = b[3].buf, *w = b[4].buf, *pr = b[5].buf, *vr = b[6].buf;
    const float *act = b[7].buf, *low = b[8].buf, *high = b[9].buf;
    const double qw = q[0], qx = q[1], qy = q[2], qz = q[3];
    const double values[19] = {
        p[0] - pr[0], p[1] - pr[1], p[2] - pr[2], v[0] - vr[0], v[1] - vr[1], v[2] - vr[2],
        1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy + qw * qz), 2 * (qx * qz - qw * qy),  /* R[:, 0] */
        2 * (qx * qy - qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz + qw * qx),  /* R[:, 1] */
        w[0], w[1], w[2], act[0], act[1], act[2], act[3],
    };
    int finite = 1;
    for (int i = 0; i < 19; i++) {
        float x = 0.0f;
        if (isfinite(values[i])) {
            x = (float)values[i]; /* beyond float32's range this is ±inf, clipped below */
        } else {
            finite = 0;
        }
        out[i] = x < low[i] ? low[i] : (x > high[i] ? high[i] : x);
    }
    for (int i = 0; i < 10; i++) PyBuffer_Release(&b[i]);
    return PyBool_FromLong(finite);
}

static PyMethodDef methods[] = {
    {"geometric_thrusts", geometric_thrusts, METH_VARARGS, geometric_thrusts_doc},
    {"observation", observation, METH_VARARGS, observation_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_kernels", "Compiled step code of the envs (see _kernels.c).", -1, methods,
};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&module); }
