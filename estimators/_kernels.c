/* Compiled inner loop of the ESKF: one IMU propagation step (nominal state and covariance).
 *
 * The same arithmetic as the NumPy reference in _eskf.py (``transition`` and ``Eskf._propagate_to``):
 *
 *     ω̂ = ω_m − b_g,  â = a_m − b_a,  a_W = R â + g
 *     Φ = I + FΔt + ½(FΔt)²,  P ← Φ P Φᵀ + diag(q_c)Δt,  Φ_acc ← Φ Φ_acc
 *     p ← p + vΔt + ½a_WΔt²,  v ← v + a_WΔt,  q ← normalize(q ⊗ Exp(ω̂Δt)),  R ← R(q)
 *
 * with F of the error state [δθ, δb_g, δv, δb_a, δp] (see _eskf.py). Products run over the nonzeros of Φ
 * only, and ΦPΦᵀ is computed as a symmetric matrix (its upper triangle, mirrored): the same values up to
 * rounding. Arrays are float64, C-contiguous; the state is written in place.
 * Only the buffer protocol is used, so the build needs no NumPy headers.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#define N 15

static int get_doubles(PyObject *obj, Py_buffer *view, Py_ssize_t count, int writable, const char *name) {
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) != 0) {
        PyErr_Format(PyExc_TypeError, "%s: expected a C-contiguous%s float64 array", name,
                     writable ? ", writable" : "");
        return -1;
    }
    const char *f = view->format;
    if (f[0] == '@' || f[0] == '=' || f[0] == '<') f++;
    if (strcmp(f, "d") != 0 || view->len != count * (Py_ssize_t)sizeof(double)) {
        PyErr_Format(PyExc_TypeError, "%s: expected %zd float64 values, got format %s and %zd bytes", name,
                     count, view->format, view->len);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

/* The nonzeros of an N×N matrix, row by row (Φ has about 80 of its 225 entries). */
typedef struct {
    int start[N + 1];
    int col[N * N];
    double val[N * N];
} Sparse;

static void sparsify(const double *A, Sparse *S) {
    int n = 0;
    for (int i = 0; i < N; i++) {
        S->start[i] = n;
        for (int k = 0; k < N; k++) {
            if (A[i * N + k] != 0.0) {
                S->col[n] = k;
                S->val[n++] = A[i * N + k];
            }
        }
    }
    S->start[N] = n;
}

/* out = A·B (out must not alias B). */
static void mul_sparse_dense(const Sparse *A, const double *B, double *out) {
    memset(out, 0, sizeof(double) * N * N);
    for (int i = 0; i < N; i++) {
        double *row = out + i * N;
        for (int n = A->start[i]; n < A->start[i + 1]; n++) {
            const double a = A->val[n], *b = B + A->col[n] * N;
            for (int j = 0; j < N; j++) row[j] += a * b[j];
        }
    }
}

/* out = B·Aᵀ, of which only the upper triangle is computed and mirrored (the result is symmetric when B = A·C
 * with C symmetric, as for ΦPΦᵀ). */
static void mul_dense_sparse_t_sym(const double *B, const Sparse *A, double *out) {
    for (int i = 0; i < N; i++) {
        const double *b = B + i * N;
        for (int j = i; j < N; j++) {
            double s = 0.0;
            for (int n = A->start[j]; n < A->start[j + 1]; n++) s += b[A->col[n]] * A->val[n];
            out[i * N + j] = s;
            out[j * N + i] = s;
        }
    }
}

/* 3×3 helpers (row-major). */
static void mul33(const double *A, const double *B, double *out) {
    for (int i = 0; i < 3; i++) {
        for (int j = 0; j < 3; j++) out[i * 3 + j] = A[i * 3] * B[j] + A[i * 3 + 1] * B[3 + j] + A[i * 3 + 2] * B[6 + j];
    }
}

static void put33(double *Phi, int row, int col, const double *B, double scale) {
    for (int i = 0; i < 3; i++) {
        for (int j = 0; j < 3; j++) Phi[(row + i) * N + col + j] += scale * B[i * 3 + j];
    }
}

/* Φ = I + FΔt + ½(FΔt)² for attitude R, ω̂ = w and â = a, block by block. With F's blocks
 * F_θθ = −[ω̂]×, F_θg = −I, F_vθ = −R[â]×, F_va = −R, F_pv = I, the square has
 * (F²)_θθ = [ω̂]×², (F²)_θg = [ω̂]×, (F²)_vθ = R[â]×[ω̂]×, (F²)_vg = R[â]×, (F²)_pθ = −R[â]×, (F²)_pa = −R. */
static void transition(const double *R, const double *w, const double *a, double dt, double *Phi) {
    const double sw[9] = {0.0, -w[2], w[1], w[2], 0.0, -w[0], -w[1], w[0], 0.0};
    const double sa[9] = {0.0, -a[2], a[1], a[2], 0.0, -a[0], -a[1], a[0], 0.0};
    double sw2[9], Rsa[9], Rsasw[9];
    mul33(sw, sw, sw2);
    mul33(R, sa, Rsa);
    mul33(Rsa, sw, Rsasw);
    const double h = 0.5 * dt * dt;
    memset(Phi, 0, sizeof(double) * N * N);
    for (int i = 0; i < N; i++) Phi[i * N + i] = 1.0;
    put33(Phi, 0, 0, sw, -dt);      /* θθ: I − [ω̂]×Δt + ½[ω̂]×²Δt² */
    put33(Phi, 0, 0, sw2, h);
    put33(Phi, 0, 3, sw, h);        /* θg: −IΔt + ½[ω̂]×Δt² */
    for (int i = 0; i < 3; i++) Phi[i * N + 3 + i] -= dt;
    put33(Phi, 6, 0, Rsa, -dt);     /* vθ: −R[â]×Δt + ½R[â]×[ω̂]×Δt² */
    put33(Phi, 6, 0, Rsasw, h);
    put33(Phi, 6, 3, Rsa, h);       /* vg: ½R[â]×Δt² */
    put33(Phi, 6, 9, R, -dt);       /* va: −RΔt */
    put33(Phi, 12, 0, Rsa, -h);     /* pθ: −½R[â]×Δt² */
    for (int i = 0; i < 3; i++) Phi[(12 + i) * N + 6 + i] += dt; /* pv: IΔt */
    put33(Phi, 12, 9, R, -h);       /* pa: −½RΔt² */
}

static void rotation(const double *q, double *R) {
    double w = q[0], x = q[1], y = q[2], z = q[3];
    R[0] = 1 - 2 * (y * y + z * z); R[1] = 2 * (x * y - w * z);     R[2] = 2 * (x * z + w * y);
    R[3] = 2 * (x * y + w * z);     R[4] = 1 - 2 * (x * x + z * z); R[5] = 2 * (y * z - w * x);
    R[6] = 2 * (x * z - w * y);     R[7] = 2 * (y * z + w * x);     R[8] = 1 - 2 * (x * x + y * y);
}

/* q ← normalize(q ⊗ Exp(phi)), as quat_mul_exp_single. */
static void quat_mul_exp(double *q, const double *phi) {
    double x = phi[0], y = phi[1], z = phi[2];
    double angle = sqrt(x * x + y * y + z * z);
    double k = angle < 1e-8 ? 0.5 - angle * angle / 48.0 : sin(0.5 * angle) / angle;
    double bw = cos(0.5 * angle), bx = k * x, by = k * y, bz = k * z;
    double aw = q[0], ax = q[1], ay = q[2], az = q[3];
    double rw = aw * bw - ax * bx - ay * by - az * bz;
    double ri = aw * bx + ax * bw + ay * bz - az * by;
    double rj = aw * by - ax * bz + ay * bw + az * bx;
    double rk = aw * bz + ax * by - ay * bx + az * bw;
    double n = sqrt(rw * rw + ri * ri + rj * rj + rk * rk);
    q[0] = rw / n; q[1] = ri / n; q[2] = rj / n; q[3] = rk / n;
}

PyDoc_STRVAR(eskf_propagate_doc,
"eskf_propagate(x, R, P, phi, w_m, a_m, dt, qc, g_z)\n--\n\n"
"One held-sample ESKF step of length dt, in place. x: (16,) [q_WB (wxyz), b_g, v_WB, b_a, p_WB];\n"
"R: (3, 3) R_WB of x's quaternion; P: (15, 15) error covariance or None (not propagated);\n"
"phi: (15, 15) accumulated transition (left-multiplied by this step's) or None; w_m, a_m: (3,) the\n"
"held gyro and accelerometer sample; qc: (15,) continuous noise densities²; g_z: gravity along W z.");

static PyObject *eskf_propagate(PyObject *self, PyObject *args) {
    PyObject *ox, *oR, *oP, *ophi, *ow, *oa, *oqc;
    double dt, g_z;
    if (!PyArg_ParseTuple(args, "OOOOOOdOd", &ox, &oR, &oP, &ophi, &ow, &oa, &dt, &oqc, &g_z)) return NULL;
    Py_buffer bx, bR, bP, bphi, bw, ba, bqc;
    int have_P = oP != Py_None, have_phi = ophi != Py_None, got = 0;
    if (get_doubles(ox, &bx, 16, 1, "x") < 0) goto fail;
    got = 1;
    if (get_doubles(oR, &bR, 9, 1, "R") < 0) goto fail;
    got = 2;
    if (have_P && get_doubles(oP, &bP, N * N, 1, "P") < 0) goto fail;
    got = 3;
    if (have_phi && get_doubles(ophi, &bphi, N * N, 1, "phi") < 0) goto fail;
    got = 4;
    if (get_doubles(ow, &bw, 3, 0, "w_m") < 0) goto fail;
    got = 5;
    if (get_doubles(oa, &ba, 3, 0, "a_m") < 0) goto fail;
    got = 6;
    if (get_doubles(oqc, &bqc, N, 0, "qc") < 0) goto fail;
    got = 7;

    double *x = bx.buf, *R = bR.buf;
    const double *w_m = bw.buf, *a_m = ba.buf, *qc = bqc.buf;
    double *q = x, *b_g = x + 4, *v = x + 7, *b_a = x + 10, *p = x + 13;
    double w[3], a[3], acc[3];
    for (int i = 0; i < 3; i++) {
        w[i] = w_m[i] - b_g[i];
        a[i] = a_m[i] - b_a[i];
    }
    for (int i = 0; i < 3; i++) acc[i] = R[i * 3] * a[0] + R[i * 3 + 1] * a[1] + R[i * 3 + 2] * a[2];
    acc[2] += g_z;
    if (have_P) {
        double Phi[N * N], M[N * N];
        Sparse Phis;
        transition(R, w, a, dt, Phi);
        sparsify(Phi, &Phis);
        double *P = bP.buf;
        mul_sparse_dense(&Phis, P, M);
        mul_dense_sparse_t_sym(M, &Phis, P);
        for (int i = 0; i < N; i++) P[i * N + i] += qc[i] * dt;
        if (have_phi) {
            double *acc_phi = bphi.buf;
            mul_sparse_dense(&Phis, acc_phi, M);
            memcpy(acc_phi, M, sizeof M);
        }
    }
    for (int i = 0; i < 3; i++) {
        p[i] = p[i] + v[i] * dt + 0.5 * acc[i] * dt * dt;
        v[i] = v[i] + acc[i] * dt;
    }
    double phi_rot[3] = {w[0] * dt, w[1] * dt, w[2] * dt};
    quat_mul_exp(q, phi_rot);
    rotation(q, R);

fail:
    if (got >= 7) PyBuffer_Release(&bqc);
    if (got >= 6) PyBuffer_Release(&ba);
    if (got >= 5) PyBuffer_Release(&bw);
    if (got >= 4 && have_phi) PyBuffer_Release(&bphi);
    if (got >= 3 && have_P) PyBuffer_Release(&bP);
    if (got >= 2) PyBuffer_Release(&bR);
    if (got >= 1) PyBuffer_Release(&bx);
    if (got < 7) return NULL;
    Py_RETURN_NONE;
}

PyDoc_STRVAR(eskf_range_update_doc,
"eskf_range_update(P, K, u, var, joseph) -> None\n--\n\n"
"The covariance update of one scalar range with H = [0 … uᵀ] (u: (3,)) and gain K (15,), in place:\n"
"P ← (I − KH)P(I − KH)ᵀ + var·KKᵀ (joseph) or (I − KH)P, then P ← ½(P + Pᵀ).");

static PyObject *eskf_range_update(PyObject *self, PyObject *args) {
    PyObject *oP, *oK, *ou;
    double var;
    int joseph;
    if (!PyArg_ParseTuple(args, "OOOdp", &oP, &oK, &ou, &var, &joseph)) return NULL;
    Py_buffer bP, bK, bu;
    if (get_doubles(oP, &bP, N * N, 1, "P") < 0) return NULL;
    if (get_doubles(oK, &bK, N, 0, "K") < 0) {
        PyBuffer_Release(&bP);
        return NULL;
    }
    if (get_doubles(ou, &bu, 3, 0, "u") < 0) {
        PyBuffer_Release(&bK);
        PyBuffer_Release(&bP);
        return NULL;
    }
    double *P = bP.buf;
    const double *K = bK.buf, *u = bu.buf;
    double PH[N], A[N * N];
    for (int i = 0; i < N; i++) {
        const double *row = P + i * N + 12;
        PH[i] = row[0] * u[0] + row[1] * u[1] + row[2] * u[2];
    }
    for (int i = 0; i < N; i++) {
        for (int j = 0; j < N; j++) A[i * N + j] = P[i * N + j] - K[i] * PH[j]; /* (I − KH)P */
    }
    if (joseph) {
        double AH[N];
        for (int i = 0; i < N; i++) {
            const double *row = A + i * N + 12;
            AH[i] = row[0] * u[0] + row[1] * u[1] + row[2] * u[2]; /* (I − KH)P Hᵀ */
        }
        for (int i = 0; i < N; i++) {
            for (int j = 0; j < N; j++) A[i * N + j] = A[i * N + j] - AH[i] * K[j] + var * K[i] * K[j];
        }
    }
    for (int i = 0; i < N; i++) {
        for (int j = i; j < N; j++) {
            double s = 0.5 * (A[i * N + j] + A[j * N + i]);
            P[i * N + j] = s;
            P[j * N + i] = s;
        }
    }
    PyBuffer_Release(&bu);
    PyBuffer_Release(&bK);
    PyBuffer_Release(&bP);
    Py_RETURN_NONE;
}

PyDoc_STRVAR(eskf_inject_doc,
"eskf_inject(x, R, dx) -> None\n--\n\n"
"x ⊕ dx in place: q ← normalize(q ⊗ Exp(dx[0:3])), R ← R(q), and the biases, velocity and position add\n"
"dx[3:15] (x: (16,) [q, b_g, v, b_a, p]; dx: (15,) [δθ, δb_g, δv, δb_a, δp]).");

static PyObject *eskf_inject(PyObject *self, PyObject *args) {
    PyObject *ox, *oR, *odx;
    if (!PyArg_ParseTuple(args, "OOO", &ox, &oR, &odx)) return NULL;
    Py_buffer bx, bR, bdx;
    if (get_doubles(ox, &bx, 16, 1, "x") < 0) return NULL;
    if (get_doubles(oR, &bR, 9, 1, "R") < 0) {
        PyBuffer_Release(&bx);
        return NULL;
    }
    if (get_doubles(odx, &bdx, N, 0, "dx") < 0) {
        PyBuffer_Release(&bR);
        PyBuffer_Release(&bx);
        return NULL;
    }
    double *x = bx.buf;
    const double *dx = bdx.buf;
    quat_mul_exp(x, dx);
    rotation(x, bR.buf);
    for (int i = 3; i < N; i++) x[i + 1] += dx[i];
    PyBuffer_Release(&bdx);
    PyBuffer_Release(&bR);
    PyBuffer_Release(&bx);
    Py_RETURN_NONE;
}

PyDoc_STRVAR(all_finite_doc,
"all_finite(*arrays) -> bool\n--\n\n"
"Whether every value of the given C-contiguous float64 arrays is finite (no NaN, no ±inf).");

static PyObject *all_finite(PyObject *self, PyObject *args) {
    int finite = 1;
    for (Py_ssize_t i = 0; i < PyTuple_GET_SIZE(args) && finite; i++) {
        Py_buffer b;
        if (PyObject_GetBuffer(PyTuple_GET_ITEM(args, i), &b, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0) return NULL;
        const char *f = b.format;
        if (f[0] == '@' || f[0] == '=' || f[0] == '<') f++;
        if (strcmp(f, "d") != 0) {
            PyErr_Format(PyExc_TypeError, "all_finite: expected float64 arrays, got format %s", b.format);
            PyBuffer_Release(&b);
            return NULL;
        }
        const double *v = b.buf;
        for (Py_ssize_t j = 0; j < b.len / (Py_ssize_t)sizeof(double); j++) {
            if (!isfinite(v[j])) {
                finite = 0;
                break;
            }
        }
        PyBuffer_Release(&b);
    }
    return PyBool_FromLong(finite);
}

static PyMethodDef methods[] = {
    {"eskf_propagate", eskf_propagate, METH_VARARGS, eskf_propagate_doc},
    {"eskf_range_update", eskf_range_update, METH_VARARGS, eskf_range_update_doc},
    {"eskf_inject", eskf_inject, METH_VARARGS, eskf_inject_doc},
    {"all_finite", all_finite, METH_VARARGS, all_finite_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_kernels", "Compiled inner loops of the estimators (see _kernels.c).", -1, methods,
};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&module); }
