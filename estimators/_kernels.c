/* toa5g's compiled inner loops: the ESKF's IMU propagation, range update and error injection, and the envs'
 * control law (geometric SE(3) controller + mixer) and observation.
 *
 * Each function does the same arithmetic as a NumPy reference in the package, and a test holds the two equal:
 *
 *   eskf_propagate     ``transition`` and ``Eskf._propagate_to`` (estimators/_eskf.py):
 *                        ω̂ = ω_m − b_g,  â = a_m − b_a,  a_W = R â + g
 *                        Φ = I + FΔt + ½(FΔt)²,  P ← Φ P Φᵀ + diag(q_c)Δt,  Φ_acc ← Φ Φ_acc
 *                        p ← p + vΔt + ½a_WΔt²,  v ← v + a_WΔt,  q ← normalize(q ⊗ Exp(ω̂Δt)),  R ← R(q)
 *                      with F of the error state [δθ, δb_g, δv, δb_a, δp]; products run over the nonzeros of Φ
 *                      only, and ΦPΦᵀ is computed as a symmetric matrix (its upper triangle, mirrored)
 *   eskf_propagate_covariance  its covariance part alone (the posterior bound, covariance blocks)
 *   eskf_range_update  the Joseph (or plain) covariance update of one scalar range
 *   eskf_inject        x ⊕ δx, as ``_boxplus``
 *   geometric_thrusts  ``GeometricController.__call__`` then ``QuadrotorDynamics.thrusts_for`` (env/):
 *                        a = −k_p(p − p_ref) − k_v(v − v_ref) + a_ref, a_z clipped to [params 10, 11], then
 *                        |a_xy| to params[9]·(a_z − g_z) (the tilt limit);  F = m(a − g_W),  T = F·R e_z
 *                        b3 = F/|F|,  b2 = b3 × (cos ψ, sin ψ, 0) normalized,  b1 = b2 × b3,  R_d = [b1 b2 b3]
 *                        e_R = ½ vee(R_dᵀR − RᵀR_d),  τ = −k_R J e_R − k_ω J ω + ω × Jω
 *                        f = clip(M⁻¹ [max(T, 0), τ], 0, f_max)
 *   observation        the envs' observation layout (env/_gym.py)
 *
 * Arrays are C-contiguous float64 (float32 where the observation says so); only the buffer protocol is used,
 * so the build needs no NumPy headers. Values agree with the references up to rounding.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#define N 15 /* error-state dimension */

/* One argument read through the buffer protocol: its name (for errors), the number of values, "d" (float64)
 * or "f" (float32), whether it is written, and whether None may stand for it. */
typedef struct {
    const char *name;
    Py_ssize_t count;
    const char *format;
    int writable;
    int optional;
} Arg;

/* Acquire the buffers of ``objs`` as ``args`` describes (a None optional gets views[i].obj == NULL); on a
 * mismatch, release what was taken, set a TypeError that says what was expected, and return -1. */
static int acquire(PyObject *const *objs, const Arg *args, int n, Py_buffer *views) {
    for (int i = 0; i < n; i++) {
        const Arg *a = &args[i];
        views[i].obj = NULL;
        if (a->optional && objs[i] == Py_None) continue;
        const char *type = a->format[0] == 'd' ? "float64" : "float32";
        const Py_ssize_t size = a->format[0] == 'd' ? (Py_ssize_t)sizeof(double) : (Py_ssize_t)sizeof(float);
        int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (a->writable ? PyBUF_WRITABLE : 0);
        if (PyObject_GetBuffer(objs[i], &views[i], flags) != 0) {
            views[i].obj = NULL;
            PyErr_Format(PyExc_TypeError, "%s: expected a C-contiguous%s %s array", a->name,
                         a->writable ? ", writable" : "", type);
        } else {
            const char *f = views[i].format;
            if (f[0] == '@' || f[0] == '=' || f[0] == '<') f++;
            if (strcmp(f, a->format) == 0 && views[i].len == a->count * size) continue;
            PyErr_Format(PyExc_TypeError, "%s: expected %zd %s values, got format %s and %zd bytes", a->name,
                         a->count, type, views[i].format, views[i].len);
        }
        for (int j = 0; j <= i; j++) {
            if (views[j].obj != NULL) PyBuffer_Release(&views[j]);
        }
        return -1;
    }
    return 0;
}

static void release(Py_buffer *views, int n) {
    for (int i = 0; i < n; i++) {
        if (views[i].obj != NULL) PyBuffer_Release(&views[i]);
    }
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

static double fmax0(double a, double b) { return a > b ? a : b; }

/* P ← ΦPΦᵀ + diag(qc)Δt and (if given) Φ_acc ← ΦΦ_acc, for Φ of attitude R, ω̂ = w and â = a. */
static void propagate_covariance(double *P, double *phi_acc, const double *R, const double *w, const double *a,
                                 double dt, const double *qc) {
    double Phi[N * N], M[N * N];
    Sparse Phis;
    transition(R, w, a, dt, Phi);
    sparsify(Phi, &Phis);
    mul_sparse_dense(&Phis, P, M);
    mul_dense_sparse_t_sym(M, &Phis, P);
    for (int i = 0; i < N; i++) P[i * N + i] += qc[i] * dt;
    if (phi_acc != NULL) {
        mul_sparse_dense(&Phis, phi_acc, M);
        memcpy(phi_acc, M, sizeof M);
    }
}

PyDoc_STRVAR(eskf_propagate_doc,
"eskf_propagate(x, R, P, phi, w_m, a_m, dt, qc, g_z)\n--\n\n"
"One held-sample ESKF step of length dt, in place. x: (16,) [q_WB (wxyz), b_g, v_WB, b_a, p_WB];\n"
"R: (3, 3) R_WB of x's quaternion; P: (15, 15) error covariance or None (not propagated);\n"
"phi: (15, 15) accumulated transition (left-multiplied by this step's) or None; w_m, a_m: (3,) the\n"
"held gyro and accelerometer sample; qc: (15,) continuous noise densities²; g_z: gravity along W z.");

static PyObject *eskf_propagate(PyObject *self, PyObject *args) {
    static const Arg spec[7] = {{"x", 16, "d", 1, 0},     {"R", 9, "d", 1, 0},  {"P", N * N, "d", 1, 1},
                                {"phi", N * N, "d", 1, 1}, {"w_m", 3, "d", 0, 0}, {"a_m", 3, "d", 0, 0},
                                {"qc", N, "d", 0, 0}};
    PyObject *o[7];
    double dt, g_z;
    Py_buffer bx, bR, bP, bphi, bw, ba, bqc;
    if (!PyArg_ParseTuple(args, "OOOOOOdOd", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &dt, &o[6], &g_z)) return NULL;
    Py_buffer views[7];
    if (acquire(o, spec, 7, views) < 0) return NULL;
    bx = views[0], bR = views[1], bP = views[2], bphi = views[3], bw = views[4], ba = views[5], bqc = views[6];
    const int have_P = bP.obj != NULL, have_phi = bphi.obj != NULL;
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
    if (have_P) propagate_covariance(bP.buf, have_phi ? bphi.buf : NULL, R, w, a, dt, qc);
    for (int i = 0; i < 3; i++) {
        p[i] = p[i] + v[i] * dt + 0.5 * acc[i] * dt * dt;
        v[i] = v[i] + acc[i] * dt;
    }
    double phi_rot[3] = {w[0] * dt, w[1] * dt, w[2] * dt};
    quat_mul_exp(q, phi_rot);
    rotation(q, R);

    release(views, 7);
    Py_RETURN_NONE;
}

PyDoc_STRVAR(eskf_propagate_covariance_doc,
"eskf_propagate_covariance(P, phi, R, w, a, dt, qc) -> None\n--\n\n"
"The covariance part of eskf_propagate alone, in place: P ← ΦPΦᵀ + diag(qc)Δt and (phi not None)\n"
"phi ← Φ·phi, for Φ of attitude R (3, 3) and the bias-corrected rates w and specific force a (3,).");

static PyObject *eskf_propagate_covariance(PyObject *self, PyObject *args) {
    static const Arg spec[6] = {{"P", N * N, "d", 1, 0}, {"phi", N * N, "d", 1, 1}, {"R", 9, "d", 0, 0},
                                {"w", 3, "d", 0, 0},     {"a", 3, "d", 0, 0},       {"qc", N, "d", 0, 0}};
    PyObject *o[6];
    double dt;
    if (!PyArg_ParseTuple(args, "OOOOOdO", &o[0], &o[1], &o[2], &o[3], &o[4], &dt, &o[5])) return NULL;
    Py_buffer v[6];
    if (acquire(o, spec, 6, v) < 0) return NULL;
    propagate_covariance(v[0].buf, v[1].obj != NULL ? v[1].buf : NULL, v[2].buf, v[3].buf, v[4].buf, dt, v[5].buf);
    release(v, 6);
    Py_RETURN_NONE;
}

PyDoc_STRVAR(eskf_range_update_doc,
"eskf_range_update(P, K, u, var, joseph) -> None\n--\n\n"
"The covariance update of one scalar range with H = [0 … uᵀ] (u: (3,)) and gain K (15,), in place:\n"
"P ← (I − KH)P(I − KH)ᵀ + var·KKᵀ (joseph) or (I − KH)P, then P ← ½(P + Pᵀ).");

static PyObject *eskf_range_update(PyObject *self, PyObject *args) {
    static const Arg spec[3] = {{"P", N * N, "d", 1, 0}, {"K", N, "d", 0, 0}, {"u", 3, "d", 0, 0}};
    PyObject *o[3];
    double var;
    int joseph;
    if (!PyArg_ParseTuple(args, "OOOdp", &o[0], &o[1], &o[2], &var, &joseph)) return NULL;
    Py_buffer views[3];
    if (acquire(o, spec, 3, views) < 0) return NULL;
    Py_buffer bP = views[0], bK = views[1], bu = views[2];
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
    release(views, 3);
    Py_RETURN_NONE;
}

PyDoc_STRVAR(eskf_inject_doc,
"eskf_inject(x, R, dx) -> None\n--\n\n"
"x ⊕ dx in place: q ← normalize(q ⊗ Exp(dx[0:3])), R ← R(q), and the biases, velocity and position add\n"
"dx[3:15] (x: (16,) [q, b_g, v, b_a, p]; dx: (15,) [δθ, δb_g, δv, δb_a, δp]).");

static PyObject *eskf_inject(PyObject *self, PyObject *args) {
    static const Arg spec[3] = {{"x", 16, "d", 1, 0}, {"R", 9, "d", 1, 0}, {"dx", N, "d", 0, 0}};
    PyObject *o[3];
    if (!PyArg_ParseTuple(args, "OOO", &o[0], &o[1], &o[2])) return NULL;
    Py_buffer views[3];
    if (acquire(o, spec, 3, views) < 0) return NULL;
    double *x = views[0].buf;
    const double *dx = views[2].buf;
    quat_mul_exp(x, dx);
    rotation(x, views[1].buf);
    for (int i = 3; i < N; i++) x[i + 1] += dx[i];
    release(views, 3);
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

PyDoc_STRVAR(geometric_thrusts_doc,
"geometric_thrusts(out, p, v, q, w, p_ref, v_ref, a_ref, yaw_ref, params, unmix, thrust_max) -> float\n--\n\n"
"Rotor thrusts [N] into out (4,) for the state p, v (3,), q (4,, wxyz), body rates w (3,) and the\n"
"reference p_ref, v_ref, a_ref (3,) and yaw_ref [rad]. params: (9,) [mass, kp, kv, kr, kw, Jxx, Jyy, Jzz,\n"
"g_z] (g_z: gravity along W z);\n"
"unmix: (4, 4) inverse mixer; thrust_max: the actuator limit. Returns the collective thrust before mixing.");

static PyObject *geometric_thrusts(PyObject *self, PyObject *args) {
    static const Arg spec[10] = {{"out", 4, "d", 1, 0},   {"p", 3, "d", 0, 0},     {"v", 3, "d", 0, 0},
                                 {"q", 4, "d", 0, 0},     {"w", 3, "d", 0, 0},     {"p_ref", 3, "d", 0, 0},
                                 {"v_ref", 3, "d", 0, 0}, {"a_ref", 3, "d", 0, 0}, {"params", 12, "d", 0, 0},
                                 {"unmix", 16, "d", 0, 0}};
    PyObject *o[10];
    double yaw, fmax;
    if (!PyArg_ParseTuple(args, "OOOOOOOOdOOd", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6], &o[7], &yaw, &o[8],
                          &o[9], &fmax))
        return NULL;
    Py_buffer b[10];
    if (acquire(o, spec, 10, b) < 0) return NULL;
    double *out = b[0].buf;
    const double *p = b[1].buf, *v = b[2].buf, *q = b[3].buf, *w = b[4].buf;
    const double *pr = b[5].buf, *vr = b[6].buf, *ar = b[7].buf, *prm = b[8].buf, *unmix = b[9].buf;
    const double m = prm[0], kp = prm[1], kv = prm[2], kr = prm[3], kw = prm[4], J[3] = {prm[5], prm[6], prm[7]};

    double R[9];
    rotation(q, R);
    const double g[3] = {0.0, 0.0, prm[8]};
    double a[3], F[3];
    for (int i = 0; i < 3; i++) a[i] = -kp * (p[i] - pr[i]) - kv * (v[i] - vr[i]) + ar[i];
    if (a[2] < prm[10]) a[2] = prm[10]; /* the vertical limits, then the tilt's (NaN passes: the env checks) */
    if (a[2] > prm[11]) a[2] = prm[11];
    const double axy = sqrt(a[0] * a[0] + a[1] * a[1]), axy_max = prm[9] * (a[2] - g[2]);
    if (axy > axy_max) {
        a[0] *= axy_max / axy;
        a[1] *= axy_max / axy;
    }
    for (int i = 0; i < 3; i++) F[i] = m * (a[i] - g[i]);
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
    release(b, 10);
    return PyFloat_FromDouble(u[0]);
}

PyDoc_STRVAR(observation_doc,
"observation(out, p, v, q, w, p_ref, v_ref, last_action, low, high) -> bool\n--\n\n"
"The envs' observation into out (19,, float32): p − p_ref, v − v_ref, the first two columns of R(q), w and\n"
"the last action (4,, float32), each rounded to float32; an entry that is not a finite number becomes 0, then\n"
"every entry is clipped to [low, high] (19,, float32). Returns whether every entry was finite.");

static PyObject *observation(PyObject *self, PyObject *args) {
    static const Arg spec[10] = {{"out", 19, "f", 1, 0},  {"p", 3, "d", 0, 0},     {"v", 3, "d", 0, 0},
                                 {"q", 4, "d", 0, 0},     {"w", 3, "d", 0, 0},     {"p_ref", 3, "d", 0, 0},
                                 {"v_ref", 3, "d", 0, 0}, {"last_action", 4, "f", 0, 0}, {"low", 19, "f", 0, 0},
                                 {"high", 19, "f", 0, 0}};
    PyObject *o[10];
    if (!PyArg_ParseTuple(args, "OOOOOOOOOO", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6], &o[7], &o[8], &o[9]))
        return NULL;
    Py_buffer b[10];
    if (acquire(o, spec, 10, b) < 0) return NULL;
    float *out = b[0].buf;
    const double *p = b[1].buf, *v = b[2].buf, *q = b[3].buf, *w = b[4].buf, *pr = b[5].buf, *vr = b[6].buf;
    const float *act = b[7].buf, *low = b[8].buf, *high = b[9].buf;
    double R[9];
    rotation(q, R);
    const double values[19] = {
        p[0] - pr[0], p[1] - pr[1], p[2] - pr[2], v[0] - vr[0], v[1] - vr[1], v[2] - vr[2],
        R[0], R[3], R[6], R[1], R[4], R[7],  /* the first two columns of R_WB */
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
    release(b, 10);
    return PyBool_FromLong(finite);
}

static PyMethodDef methods[] = {
    {"eskf_propagate", eskf_propagate, METH_VARARGS, eskf_propagate_doc},
    {"eskf_propagate_covariance", eskf_propagate_covariance, METH_VARARGS, eskf_propagate_covariance_doc},
    {"eskf_range_update", eskf_range_update, METH_VARARGS, eskf_range_update_doc},
    {"eskf_inject", eskf_inject, METH_VARARGS, eskf_inject_doc},
    {"all_finite", all_finite, METH_VARARGS, all_finite_doc},
    {"geometric_thrusts", geometric_thrusts, METH_VARARGS, geometric_thrusts_doc},
    {"observation", observation, METH_VARARGS, observation_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "_kernels",
    .m_doc = "toa5g's compiled inner loops (see _kernels.c).",
    .m_size = -1,
    .m_methods = methods,
};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&module); }
