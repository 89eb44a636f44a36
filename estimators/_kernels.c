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
 *   eskf_range_geometry, eskf_range_fuse  ``Eskf._update_range`` in two calls: a range's linearization and P Hᵀ,
 *                      then the gain, the Joseph / plain / given-posterior covariance update and the injection
 *   ep_smooth          ``ep_smooth_reference``: expectation propagation over recorded epochs (the EP window)
 *   stacked_update     ``stacked_update_reference``: one vector update (Joseph form) with an H that is nonzero in a
 *                      few columns (the ESKF's pseudorange and TDoA epochs)
 *   eskf_range_cell    the same for a quantized range fused by its cell (``cell_posterior``, ``implied_site``)
 *   rest_spreads, ring_put  the rest test's window statistics and its ring buffer's write (``RestDetector``,
 *                      estimators/_stationary.py)
 *   eskf_inject        x ⊕ δx, as ``_boxplus``
 *   geometric_thrusts  ``GeometricController.__call__`` then ``QuadrotorDynamics.thrusts_for`` (env/):
 *                        a = −k_p(p − p_ref) − k_v(v − v_ref) + a_ref, a_z clipped to [params 10, 11], then
 *                        |a_xy| to params[9]·(a_z − g_z) (the tilt limit);  F = m(a − g_W),  T = F·R e_z
 *                        b3 = F/|F|,  b2 = b3 × (cos ψ, sin ψ, 0) normalized,  b1 = b2 × b3,  R_d = [b1 b2 b3]
 *                        e_R = ½ vee(R_dᵀR − RᵀR_d),  τ = −k_R J e_R − k_ω J ω + ω × Jω
 *                        f = clip(M⁻¹ [max(T, 0), τ], 0, f_max), the yaw torque scaled down first where a rotor
 *                        would leave [0, f_max] (``QuadrotorDynamics.thrusts_for``)
 *   observation        the envs' observation layout (env/_gym.py)
 *   eskf_propagate_batch, geometric_thrusts_batch, observation_batch
 *                      the same for n vehicles at once (the batched vector env, env/_vector.py): one call, the
 *                      per-vehicle code above row by row, so each row has the bits of the single call
 *
 * Arrays are C-contiguous float64 (float32 where the observation says so); only the buffer protocol is used,
 * so the build needs no NumPy headers. Values agree with the references up to rounding.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define N 15 /* error-state dimension */

/* One argument read through the buffer protocol: its name (for errors), the number of values, "d" (float64)
 * "f" (float32) or "B" (uint8), whether it is written, and whether None may stand for it. */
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
        const char f0 = a->format[0];
        const char *type = f0 == 'd' ? "float64" : (f0 == 'f' ? "float32" : "uint8");
        const Py_ssize_t size = f0 == 'd' ? (Py_ssize_t)sizeof(double) : (f0 == 'f' ? (Py_ssize_t)sizeof(float) : 1);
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

/* The batch size of a batch kernel: the rows of ``obj``, a buffer of ``per_row`` float64 values per row (the
 * kernel's acquire then checks every argument against it); -1 with the buffer error set. */
static Py_ssize_t batch_rows(PyObject *obj, Py_ssize_t per_row) {
    Py_buffer b;
    if (PyObject_GetBuffer(obj, &b, PyBUF_C_CONTIGUOUS) != 0) return -1;
    const Py_ssize_t n = b.len / (per_row * (Py_ssize_t)sizeof(double));
    PyBuffer_Release(&b);
    return n;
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

/* out[3 rows] += Phi[row0:row0+3, col0:col0+3] · X[col0:col0+3, :] (X: N×N; out: 3 rows of N). */
static void add_block_rows(double *out, const double *Phi, int row0, int col0, const double *X) {
    for (int i = 0; i < 3; i++) {
        double *o = out + i * N;
        for (int l = 0; l < 3; l++) {
            const double m = Phi[(row0 + i) * N + col0 + l], *x = X + (col0 + l) * N;
            for (int j = 0; j < N; j++) o[j] += m * x[j];
        }
    }
}

/* out = Φ·X for Φ of ``transition``, by its blocks: θ rows A·X_θ + B·X_g; g rows X_g; v rows C·X_θ + D·X_g + X_v
 * + E·X_a; a rows X_a; p rows F·X_θ + Δt·X_v + G·X_a + X_p (its other blocks are 0, I or Δt·I). */
static void phi_left(const double *Phi, const double *X, double *out) {
    const double dt = Phi[12 * N + 6];
    memset(out, 0, sizeof(double) * 3 * N);                  /* θ */
    add_block_rows(out, Phi, 0, 0, X);
    add_block_rows(out, Phi, 0, 3, X);
    memcpy(out + 3 * N, X + 3 * N, sizeof(double) * 3 * N);  /* g */
    memcpy(out + 6 * N, X + 6 * N, sizeof(double) * 3 * N);  /* v */
    add_block_rows(out + 6 * N, Phi, 6, 0, X);
    add_block_rows(out + 6 * N, Phi, 6, 3, X);
    add_block_rows(out + 6 * N, Phi, 6, 9, X);
    memcpy(out + 9 * N, X + 9 * N, sizeof(double) * 3 * N);  /* a */
    for (int i = 12; i < N; i++) {                           /* p */
        for (int j = 0; j < N; j++) out[i * N + j] = X[i * N + j] + dt * X[(i - 6) * N + j];
    }
    add_block_rows(out + 12 * N, Phi, 12, 0, X);
    add_block_rows(out + 12 * N, Phi, 12, 9, X);
}

/* P ← ΦPΦᵀ + diag(qc)Δt and (if given) Φ_acc ← ΦΦ_acc, for Φ of attitude R, ω̂ = w and â = a: ΦPΦᵀ as Φ·(Φ·P)ᵀ
 * (P symmetric), symmetrized. */
static void propagate_covariance(double *P, double *phi_acc, const double *R, const double *w, const double *a,
                                 double dt, const double *qc) {
    double Phi[N * N], M[N * N], T[N * N];
    transition(R, w, a, dt, Phi);
    phi_left(Phi, P, M);
    for (int i = 0; i < N; i++) {
        for (int j = 0; j < N; j++) T[i * N + j] = M[j * N + i];
    }
    phi_left(Phi, T, M);
    for (int i = 0; i < N; i++) {
        for (int j = i; j < N; j++) {
            const double v = 0.5 * (M[i * N + j] + M[j * N + i]);
            P[i * N + j] = v;
            P[j * N + i] = v;
        }
        P[i * N + i] += qc[i] * dt;
    }
    if (phi_acc != NULL) {
        phi_left(Phi, phi_acc, M);
        memcpy(phi_acc, M, sizeof M);
    }
}

PyDoc_STRVAR(eskf_propagate_doc,
"eskf_propagate(x, R, P, phi, w_m, a_m, dt, qc, g_z)\n--\n\n"
"One held-sample ESKF step of length dt, in place. x: (16,) [q_WB (wxyz), b_g, v_WB, b_a, p_WB];\n"
"R: (3, 3) R_WB of x's quaternion; P: (15, 15) error covariance or None (not propagated);\n"
"phi: (15, 15) accumulated transition (left-multiplied by this step's) or None; w_m, a_m: (3,) the\n"
"held gyro and accelerometer sample; qc: (15,) continuous noise densities²; g_z: gravity along W z.");

/* One held-sample step of the nominal state x (16,) and its R (3×3), and of P and Φ_acc where given. */
static void propagate_one(double *x, double *R, double *P, double *phi, const double *w_m, const double *a_m,
                          double dt, const double *qc, double g_z) {
    double *q = x, *b_g = x + 4, *v = x + 7, *b_a = x + 10, *p = x + 13;
    double w[3], a[3], acc[3];
    for (int i = 0; i < 3; i++) {
        w[i] = w_m[i] - b_g[i];
        a[i] = a_m[i] - b_a[i];
    }
    for (int i = 0; i < 3; i++) acc[i] = R[i * 3] * a[0] + R[i * 3 + 1] * a[1] + R[i * 3 + 2] * a[2];
    acc[2] += g_z;
    if (P != NULL) propagate_covariance(P, phi, R, w, a, dt, qc);
    for (int i = 0; i < 3; i++) {
        p[i] = p[i] + v[i] * dt + 0.5 * acc[i] * dt * dt;
        v[i] = v[i] + acc[i] * dt;
    }
    double phi_rot[3] = {w[0] * dt, w[1] * dt, w[2] * dt};
    quat_mul_exp(q, phi_rot);
    rotation(q, R);
}

static PyObject *eskf_propagate(PyObject *self, PyObject *args) {
    static const Arg spec[7] = {{"x", 16, "d", 1, 0},     {"R", 9, "d", 1, 0},  {"P", N * N, "d", 1, 1},
                                {"phi", N * N, "d", 1, 1}, {"w_m", 3, "d", 0, 0}, {"a_m", 3, "d", 0, 0},
                                {"qc", N, "d", 0, 0}};
    PyObject *o[7];
    double dt, g_z;
    if (!PyArg_ParseTuple(args, "OOOOOOdOd", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &dt, &o[6], &g_z)) return NULL;
    Py_buffer b[7];
    if (acquire(o, spec, 7, b) < 0) return NULL;
    propagate_one(b[0].buf, b[1].buf, b[2].obj != NULL ? b[2].buf : NULL,
                  b[2].obj != NULL && b[3].obj != NULL ? b[3].buf : NULL, b[4].buf, b[5].buf, dt, b[6].buf, g_z);
    release(b, 7);
    Py_RETURN_NONE;
}

PyDoc_STRVAR(eskf_propagate_batch_doc,
"eskf_propagate_batch(x, R, P, phi, w_m, a_m, dt, mode, qc, g_z)\n--\n\n"
"eskf_propagate for n filters at once, in place: x (n, 16), R (n, 3, 3), P and phi (n, 15, 15), w_m and a_m\n"
"(n, 3), dt (n,); mode (n,) uint8 per filter: 0 skips it, 1 propagates x and R only, 3 also P, 7 also phi\n"
"(its bits: 1 the state, 2 P, 4 phi); qc (n, 15) each filter's densities². The same arithmetic as\n"
"eskf_propagate, row by row.");

static PyObject *eskf_propagate_batch(PyObject *self, PyObject *args) {
    PyObject *o[9];
    double g_z;
    if (!PyArg_ParseTuple(args, "OOOOOOOOOd", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6], &o[7], &o[8], &g_z))
        return NULL;
    const Py_ssize_t n = batch_rows(o[6], 1);
    if (n < 0) return NULL;
    const Arg spec[9] = {{"x", n * 16, "d", 1, 0},     {"R", n * 9, "d", 1, 0},  {"P", n * N * N, "d", 1, 0},
                         {"phi", n * N * N, "d", 1, 0}, {"w_m", n * 3, "d", 0, 0}, {"a_m", n * 3, "d", 0, 0},
                         {"dt", n, "d", 0, 0},          {"mode", n, "B", 0, 0},    {"qc", n * N, "d", 0, 0}};
    Py_buffer b[9];
    if (acquire(o, spec, 9, b) < 0) return NULL;
    double *x = b[0].buf, *R = b[1].buf, *P = b[2].buf, *phi = b[3].buf;
    const double *w = b[4].buf, *a = b[5].buf, *dt = b[6].buf, *qc = b[8].buf;
    const unsigned char *mode = b[7].buf;
    for (Py_ssize_t i = 0; i < n; i++) {
        if (!(mode[i] & 1)) continue;
        propagate_one(x + 16 * i, R + 9 * i, mode[i] & 2 ? P + N * N * i : NULL,
                      (mode[i] & 6) == 6 ? phi + N * N * i : NULL, w + 3 * i, a + 3 * i, dt[i], qc + N * i, g_z);
    }
    release(b, 9);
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

/* The covariance update of one scalar range with H = [0 … uᵀ], gain K and P Hᵀ = PH, in place: mode 0 the Joseph
 * form (I − KH)P(I − KH)ᵀ + var·KKᵀ, mode 1 (I − KH)P, mode 2 P − var·K PHᵀ (var: the shrink factor); then
 * P ← ½(P + Pᵀ). */
static void range_covariance(double *P, const double *K, const double *PH, const double *u, double var, int mode) {
    double A[N * N];
    if (mode == 2) {
        for (int i = 0; i < N; i++) {
            for (int j = 0; j < N; j++) A[i * N + j] = P[i * N + j] - var * K[i] * PH[j];
        }
    } else {
        for (int i = 0; i < N; i++) {
            for (int j = 0; j < N; j++) A[i * N + j] = P[i * N + j] - K[i] * PH[j]; /* (I − KH)P */
        }
        if (mode == 0) {
            double AH[N];
            for (int i = 0; i < N; i++) {
                const double *row = A + i * N + 12;
                AH[i] = row[0] * u[0] + row[1] * u[1] + row[2] * u[2]; /* (I − KH)P Hᵀ */
            }
            for (int i = 0; i < N; i++) {
                for (int j = 0; j < N; j++) A[i * N + j] = A[i * N + j] - AH[i] * K[j] + var * K[i] * K[j];
            }
        }
    }
    for (int i = 0; i < N; i++) {
        for (int j = i; j < N; j++) {
            double s = 0.5 * (A[i * N + j] + A[j * N + i]);
            P[i * N + j] = s;
            P[j * N + i] = s;
        }
    }
}

/* x ⊕ dx in place for x (16,) [q, b_g, v, b_a, p] and dx (15,) [δθ, δb_g, δv, δb_a, δp]; R ← R(q). */
static void inject(double *x, double *R, const double *dx) {
    quat_mul_exp(x, dx);
    rotation(x, R);
    for (int i = 3; i < N; i++) x[i + 1] += dx[i];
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
    double *P = views[0].buf;
    const double *K = views[1].buf, *u = views[2].buf;
    double PH[N];
    for (int i = 0; i < N; i++) {
        const double *row = P + i * N + 12;
        PH[i] = row[0] * u[0] + row[1] * u[1] + row[2] * u[2];
    }
    range_covariance(P, K, PH, u, var, joseph ? 0 : 1);
    release(views, 3);
    Py_RETURN_NONE;
}

PyDoc_STRVAR(eskf_range_geometry_doc,
"eskf_range_geometry(x, P, p_lin, p_wa, out) -> (d, uᵀP_pp u)\n--\n\n"
"One range's linearization, into out (20,): [d, uᵀP_pp u, u (3), P Hᵀ (15)] with u = (p_lin − p_wa)/‖·‖ and\n"
"d = ‖p_lin − p_wa‖ + u·(p − p_lin) (x: (16,) [q, b_g, v, b_a, p]; P: (15, 15)); d = NaN when p_lin is on the\n"
"antenna (no direction: the caller skips the range). Returns out's first two values.");

static PyObject *eskf_range_geometry(PyObject *self, PyObject *args) {
    static const Arg spec[5] = {{"x", 16, "d", 0, 0}, {"P", N * N, "d", 0, 0}, {"p_lin", 3, "d", 0, 0},
                                {"p_wa", 3, "d", 0, 0}, {"out", 20, "d", 1, 0}};
    PyObject *o[5];
    if (!PyArg_ParseTuple(args, "OOOOO", &o[0], &o[1], &o[2], &o[3], &o[4])) return NULL;
    Py_buffer v[5];
    if (acquire(o, spec, 5, v) < 0) return NULL;
    const double *x = v[0].buf, *P = v[1].buf, *pl = v[2].buf, *pa = v[3].buf;
    double *out = v[4].buf;
    const double dx = pl[0] - pa[0], dy = pl[1] - pa[1], dz = pl[2] - pa[2];
    double d = sqrt(dx * dx + dy * dy + dz * dz);
    memset(out, 0, sizeof(double) * 20);
    out[0] = NAN;
    if (d >= 1e-6) {
        const double u[3] = {dx / d, dy / d, dz / d};
        const double *p = x + 13;
        d += u[0] * (p[0] - pl[0]) + u[1] * (p[1] - pl[1]) + u[2] * (p[2] - pl[2]);
        for (int i = 0; i < N; i++) {
            const double *row = P + i * N + 12;
            out[5 + i] = row[0] * u[0] + row[1] * u[1] + row[2] * u[2];
        }
        out[0] = d;
        out[1] = u[0] * out[5 + 12] + u[1] * out[5 + 13] + u[2] * out[5 + 14];
        out[2] = u[0], out[3] = u[1], out[4] = u[2];
    }
    const double d_out = out[0], prior = out[1];
    release(v, 5);
    return Py_BuildValue("(dd)", d_out, prior);
}

/* ``eskf_range_fuse``'s work on its buffers: K = P Hᵀ / divisor, the covariance update of ``mode`` with ``var``
 * (range_covariance), then x ⊕ K·innovation, R ← R(q). */
static void fuse_range(double *x, double *R, double *P, const double *geo, double divisor, double innovation,
                       double var, int mode) {
    const double *u = geo + 2, *PH = geo + 5;
    double K[N], dx[N];
    for (int i = 0; i < N; i++) K[i] = PH[i] / divisor;
    range_covariance(P, K, PH, u, var, mode);
    for (int i = 0; i < N; i++) dx[i] = K[i] * innovation;
    inject(x, R, dx);
}

PyDoc_STRVAR(eskf_range_fuse_doc,
"eskf_range_fuse(x, R, P, geometry, divisor, innovation, var, mode) -> None\n--\n\n"
"Fuse one range in place from its eskf_range_geometry output: K = P Hᵀ / divisor, then mode 0: the Joseph form\n"
"(I − KH)P(I − KH)ᵀ + var·KKᵀ; mode 1: (I − KH)P; mode 2: P − var·K(P Hᵀ)ᵀ (a posterior of given moments,\n"
"var = 1 − posterior/prior variance); P symmetrized, then x ⊕ K·innovation (x: (16,), R: (3, 3) of x's q).");

static PyObject *eskf_range_fuse(PyObject *self, PyObject *args) {
    static const Arg spec[4] = {{"x", 16, "d", 1, 0}, {"R", 9, "d", 1, 0}, {"P", N * N, "d", 1, 0},
                                {"geometry", 20, "d", 0, 0}};
    PyObject *o[4];
    double divisor, innovation, var;
    int mode;
    if (!PyArg_ParseTuple(args, "OOOOdddi", &o[0], &o[1], &o[2], &o[3], &divisor, &innovation, &var, &mode))
        return NULL;
    if (mode < 0 || mode > 2) return PyErr_Format(PyExc_ValueError, "eskf_range_fuse: mode must be 0, 1 or 2, got %d", mode);
    Py_buffer v[4];
    if (acquire(o, spec, 4, v) < 0) return NULL;
    fuse_range(v[0].buf, v[1].buf, v[2].buf, v[3].buf, divisor, innovation, var, mode);
    release(v, 4);
    Py_RETURN_NONE;
}

/* ``cell_posterior`` (estimators/_quantized.py): mean and variance of a range with prior N(m, P) given that
 * range + N(0, σ_t²) lies in z ± cell/2; returns 0 when the cell's prior mass is below min_mass. */
static int cell_moments(double m, double P, double z, double cell, double sigma_t, double min_mass, double *mean,
                        double *var) {
    const double tau = sqrt(P + sigma_t * sigma_t);
    const double alpha = (z - 0.5 * cell - m) / tau, beta = (z + 0.5 * cell - m) / tau;
    const double mass = 0.5 * (erf(beta / sqrt(2.0)) - erf(alpha / sqrt(2.0)));
    if (mass < min_mass) return 0;
    const double s = sqrt(2.0 * M_PI);
    const double pa = exp(-0.5 * alpha * alpha) / s, pb = exp(-0.5 * beta * beta) / s;
    const double ratio = (pa - pb) / mass;
    *mean = m + P / tau * ratio;
    double v = P - (P * P / (tau * tau)) * (ratio * ratio - (alpha * pa - beta * pb) / mass);
    const double low = P * sigma_t * sigma_t / (P + sigma_t * sigma_t);
    *var = fmin(fmax(v, low), P);
    return 1;
}

PyDoc_STRVAR(eskf_range_cell_doc,
"eskf_range_cell(x, R, P, geometry, z, cell, blur, min_mass) -> (lam, nu) or None\n--\n\n"
"Fuse one quantized range by its cell, in place, from its eskf_range_geometry output: the range's posterior\n"
"moments given that it lies in z ± cell/2 blurred by N(0, blur²) (``cell_posterior``), then x and P moved to\n"
"them (eskf_range_fuse mode 2). Returns the Gaussian site the update amounts to (``implied_site``), or None,\n"
"changing nothing, when the cell's prior mass is below min_mass (the caller fuses a Gaussian instead).");

static PyObject *eskf_range_cell(PyObject *self, PyObject *args) {
    static const Arg spec[4] = {{"x", 16, "d", 1, 0}, {"R", 9, "d", 1, 0}, {"P", N * N, "d", 1, 0},
                                {"geometry", 20, "d", 0, 0}};
    PyObject *o[4];
    double z, cell, blur, min_mass;
    if (!PyArg_ParseTuple(args, "OOOOdddd", &o[0], &o[1], &o[2], &o[3], &z, &cell, &blur, &min_mass)) return NULL;
    Py_buffer v[4];
    if (acquire(o, spec, 4, v) < 0) return NULL;
    const double *geo = v[3].buf;
    const double d = geo[0], prior = geo[1];
    double mean, var;
    if (!cell_moments(d, prior, z, cell, blur, min_mass, &mean, &var)) {
        release(v, 4);
        Py_RETURN_NONE;
    }
    fuse_range(v[0].buf, v[1].buf, v[2].buf, geo, prior, mean - d, 1.0 - var / prior, 2);
    release(v, 4);
    const double lam = 1.0 / var - 1.0 / prior; /* implied_site */
    if (lam < 1e-6) return Py_BuildValue("(dd)", 1e-6, 1e-6 * z);
    return Py_BuildValue("(dd)", lam, mean / var - d / prior);
}

PyDoc_STRVAR(rest_spreads_doc,
"rest_spreads(ring, count, window_s) -> (n, t_oldest, t_newest, hf, accel, gyro)\n--\n\n"
"The rest test's window statistics (``RestDetector``) over a ring buffer of IMU samples, ring (L, 7) with\n"
"ring[k % L] = [t, ω (3), a (3)] for the k-th of ``count`` samples: the window is the samples with\n"
"t ≥ t_newest − window_s; n its size, accel and gyro the norms of its per-axis standard deviations, hf that of\n"
"the accelerometer's sample-to-sample differences over √2. n = -1 when the window fills the ring (it needs a\n"
"larger one), n = 0 for an empty ring.");

/* The norm of the per-axis (population) standard deviations of the 3-vectors at offset ``off`` of the n ring rows
 * from ``first`` on (wrapping at L), or of their n − 1 successive differences (``diff``); two passes. */
static double spread3(const double *ring, Py_ssize_t L, Py_ssize_t first, Py_ssize_t n, int off, int diff) {
    const Py_ssize_t m = diff ? n - 1 : n;
    double mean[3] = {0.0, 0.0, 0.0}, ss[3] = {0.0, 0.0, 0.0};
    for (int pass = 0; pass < 2; pass++) {
        for (Py_ssize_t k = 0; k < m; k++) {
            const double *a = ring + ((first + k) % L) * 7 + off, *b = ring + ((first + k + 1) % L) * 7 + off;
            for (int i = 0; i < 3; i++) {
                const double value = diff ? b[i] - a[i] : a[i];
                if (pass == 0) mean[i] += value;
                else ss[i] += (value - mean[i]) * (value - mean[i]);
            }
        }
        if (pass == 0) {
            for (int i = 0; i < 3; i++) mean[i] /= (double)m;
        }
    }
    return sqrt(ss[0] / (double)m + ss[1] / (double)m + ss[2] / (double)m);
}

/* The rest test's ring (L, 7) float64, C-contiguous (writable when asked), with ``count`` >= 0 samples written: L,
 * or -1 with the buffer released and a TypeError naming ``name`` set. */
static Py_ssize_t ring_buffer(PyObject *obj, Py_ssize_t count, int writable, const char *name, Py_buffer *b) {
    if (PyObject_GetBuffer(obj, b, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0)) != 0)
        return -1;
    const char *f = b->format;
    if (f[0] == '@' || f[0] == '=' || f[0] == '<') f++;
    const Py_ssize_t L = b->len / (7 * (Py_ssize_t)sizeof(double));
    if (strcmp(f, "d") != 0 || L < 1 || b->len != L * 7 * (Py_ssize_t)sizeof(double) || count < 0) {
        PyErr_Format(PyExc_TypeError, "%s: expected a%s C-contiguous float64 (L, 7) ring and a count >= 0, got "
                     "format %s, %zd bytes, count %zd", name, writable ? " writable" : "", b->format, b->len, count);
        PyBuffer_Release(b);
        return -1;
    }
    return L;
}

static PyObject *rest_spreads(PyObject *self, PyObject *args) {
    PyObject *obj;
    Py_ssize_t count;
    double window;
    if (!PyArg_ParseTuple(args, "Ond", &obj, &count, &window)) return NULL;
    Py_buffer b;
    const Py_ssize_t L = ring_buffer(obj, count, 0, "rest_spreads", &b);
    if (L < 0) return NULL;
    const double *ring = b.buf;
    PyObject *out;
    if (count == 0) {
        out = Py_BuildValue("(nddddd)", (Py_ssize_t)0, 0.0, 0.0, 0.0, 0.0, 0.0);
    } else {
        const Py_ssize_t newest = (count - 1) % L, held = count < L ? count : L;
        const double t_new = ring[newest * 7], t_from = t_new - window;
        Py_ssize_t n = 1;
        while (n < held && ring[((newest - n) % L + L) % L * 7] >= t_from) n++;
        if (n == held && count > L) { /* the oldest sample held is still in the window */
            out = Py_BuildValue("(nddddd)", (Py_ssize_t)-1, 0.0, 0.0, 0.0, 0.0, 0.0);
        } else {
            const Py_ssize_t first = ((newest - n + 1) % L + L) % L;
            const double hf = n > 1 ? spread3(ring, L, first, n, 4, 1) / sqrt(2.0) : 0.0;
            out = Py_BuildValue("(nddddd)", n, ring[first * 7], t_new, hf, spread3(ring, L, first, n, 4, 0),
                                spread3(ring, L, first, n, 1, 0));
        }
    }
    PyBuffer_Release(&b);
    return out;
}

PyDoc_STRVAR(ring_put_doc,
"ring_put(ring, count, t, w, a, window_s) -> bool\n--\n\n"
"Write the IMU sample number ``count`` [t, w (3), a (3)] into row count % L of the ring (L, 7) of a rest test\n"
"(``RestDetector.add``); False, writing nothing, when that row holds a sample still within window_s of t (the\n"
"window would not fit: the caller grows the ring).");

static PyObject *ring_put(PyObject *self, PyObject *args) {
    PyObject *o[3];
    Py_ssize_t count;
    double t, window;
    if (!PyArg_ParseTuple(args, "OndOOd", &o[0], &count, &t, &o[1], &o[2], &window)) return NULL;
    Py_buffer b;
    const Py_ssize_t L = ring_buffer(o[0], count, 1, "ring_put", &b);
    if (L < 0) return NULL;
    static const Arg spec[2] = {{"w", 3, "d", 0, 0}, {"a", 3, "d", 0, 0}};
    Py_buffer v[2];
    if (acquire(o + 1, spec, 2, v) < 0) {
        PyBuffer_Release(&b);
        return NULL;
    }
    double *row = (double *)b.buf + (count % L) * 7;
    const int room = count < L || row[0] < t - window;
    if (room) {
        const double *w = v[0].buf, *a = v[1].buf;
        row[0] = t;
        for (int i = 0; i < 3; i++) row[1 + i] = w[i], row[4 + i] = a[i];
    }
    release(v, 2);
    PyBuffer_Release(&b);
    return PyBool_FromLong(room);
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
    inject(views[0].buf, views[1].buf, views[2].buf);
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

/* The control law and mixer of one vehicle (see geometric_thrusts); returns the collective thrust. */
static double thrusts_one(double *out, const double *p, const double *v, const double *q, const double *w,
                          const double *pr, const double *vr, const double *ar, double yaw, const double *prm,
                          const double *unmix, double fmax) {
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
    double f[4];
    int saturated = 0;
    for (int i = 0; i < 4; i++) {
        f[i] = unmix[i * 4] * u[0] + unmix[i * 4 + 1] * u[1] + unmix[i * 4 + 2] * u[2] + unmix[i * 4 + 3] * u[3];
        saturated |= f[i] < 0.0 || f[i] > fmax;
    }
    if (saturated) { /* yaw gives way first: the largest share of the yaw torque that keeps every rotor in range */
        double share = 1.0, base[4], yaw_part[4];
        for (int i = 0; i < 4; i++) {
            base[i] = unmix[i * 4] * u[0] + unmix[i * 4 + 1] * u[1] + unmix[i * 4 + 2] * u[2];
            yaw_part[i] = unmix[i * 4 + 3] * u[3];
            const double y = yaw_part[i];
            if (y > 0.0 && base[i] + y > fmax) share = fmin(share, fmax0((fmax - base[i]) / y, 0.0));
            if (y < 0.0 && base[i] + y < 0.0) share = fmin(share, fmax0(-base[i] / y, 0.0));
        }
        for (int i = 0; i < 4; i++) f[i] = base[i] + share * yaw_part[i];
    }
    for (int i = 0; i < 4; i++) out[i] = f[i] < 0.0 ? 0.0 : (f[i] > fmax ? fmax : f[i]); /* NaN stays NaN */
    return u[0];
}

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
    const double thrust = thrusts_one(b[0].buf, b[1].buf, b[2].buf, b[3].buf, b[4].buf, b[5].buf, b[6].buf,
                                      b[7].buf, yaw, b[8].buf, b[9].buf, fmax);
    release(b, 10);
    return PyFloat_FromDouble(thrust);
}

PyDoc_STRVAR(geometric_thrusts_batch_doc,
"geometric_thrusts_batch(out, p, v, q, w, p_ref, v_ref, a_ref, yaw_ref, params, unmix, thrust_max)\n--\n\n"
"geometric_thrusts for n vehicles, row by row: out (n, 4); p, v, w, p_ref, v_ref, a_ref (n, 3); q (n, 4);\n"
"yaw_ref (n,); params, unmix and thrust_max as there (shared).");

static PyObject *geometric_thrusts_batch(PyObject *self, PyObject *args) {
    PyObject *o[11];
    double fmax;
    if (!PyArg_ParseTuple(args, "OOOOOOOOOOOd", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6], &o[7], &o[8], &o[9],
                          &o[10], &fmax))
        return NULL;
    const Py_ssize_t n = batch_rows(o[8], 1);
    if (n < 0) return NULL;
    const Arg spec[11] = {{"out", n * 4, "d", 1, 0},   {"p", n * 3, "d", 0, 0},      {"v", n * 3, "d", 0, 0},
                          {"q", n * 4, "d", 0, 0},     {"w", n * 3, "d", 0, 0},      {"p_ref", n * 3, "d", 0, 0},
                          {"v_ref", n * 3, "d", 0, 0}, {"a_ref", n * 3, "d", 0, 0},  {"yaw_ref", n, "d", 0, 0},
                          {"params", 12, "d", 0, 0},   {"unmix", 16, "d", 0, 0}};
    Py_buffer b[11];
    if (acquire(o, spec, 11, b) < 0) return NULL;
    double *out = b[0].buf;
    const double *p = b[1].buf, *v = b[2].buf, *q = b[3].buf, *w = b[4].buf, *pr = b[5].buf, *vr = b[6].buf;
    const double *ar = b[7].buf, *yaw = b[8].buf;
    for (Py_ssize_t i = 0; i < n; i++)
        thrusts_one(out + 4 * i, p + 3 * i, v + 3 * i, q + 4 * i, w + 3 * i, pr + 3 * i, vr + 3 * i, ar + 3 * i, yaw[i],
                    b[9].buf, b[10].buf, fmax);
    release(b, 11);
    Py_RETURN_NONE;
}

PyDoc_STRVAR(observation_doc,
"observation(out, p, v, q, w, p_ref, v_ref, last_action, low, high) -> bool\n--\n\n"
"The envs' observation into out (19,, float32): p − p_ref, v − v_ref, the first two columns of R(q), w and\n"
"the last action (4,, float32), each rounded to float32; an entry that is not a finite number becomes 0, then\n"
"every entry is clipped to [low, high] (19,, float32). Returns whether every entry was finite.");

/* The observation of one vehicle (see observation); returns whether every entry was finite. */
static int observation_one(float *out, const double *p, const double *v, const double *q, const double *w,
                           const double *pr, const double *vr, const float *act, const float *low,
                           const float *high) {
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
    return finite;
}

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
    const int finite = observation_one(b[0].buf, b[1].buf, b[2].buf, b[3].buf, b[4].buf, b[5].buf, b[6].buf, b[7].buf,
                                       b[8].buf, b[9].buf);
    release(b, 10);
    return PyBool_FromLong(finite);
}

PyDoc_STRVAR(observation_batch_doc,
"observation_batch(out, p, v, q, w, p_ref, v_ref, last_action, low, high)\n--\n\n"
"observation for n vehicles, row by row: out (n, 19) float32; p, v, w, p_ref, v_ref (n, 3); q (n, 4);\n"
"last_action (n, 4) float32; low, high (19,) float32 (shared).");

static PyObject *observation_batch(PyObject *self, PyObject *args) {
    PyObject *o[10];
    if (!PyArg_ParseTuple(args, "OOOOOOOOOO", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6], &o[7], &o[8], &o[9]))
        return NULL;
    const Py_ssize_t n = batch_rows(o[3], 4);
    if (n < 0) return NULL;
    const Arg spec[10] = {{"out", n * 19, "f", 1, 0},  {"p", n * 3, "d", 0, 0},     {"v", n * 3, "d", 0, 0},
                          {"q", n * 4, "d", 0, 0},     {"w", n * 3, "d", 0, 0},     {"p_ref", n * 3, "d", 0, 0},
                          {"v_ref", n * 3, "d", 0, 0}, {"last_action", n * 4, "f", 0, 0}, {"low", 19, "f", 0, 0},
                          {"high", 19, "f", 0, 0}};
    Py_buffer b[10];
    if (acquire(o, spec, 10, b) < 0) return NULL;
    float *out = b[0].buf;
    const double *p = b[1].buf, *v = b[2].buf, *q = b[3].buf, *w = b[4].buf, *pr = b[5].buf, *vr = b[6].buf;
    const float *act = b[7].buf;
    for (Py_ssize_t i = 0; i < n; i++)
        observation_one(out + 19 * i, p + 3 * i, v + 3 * i, q + 4 * i, w + 3 * i, pr + 3 * i, vr + 3 * i, act + 4 * i,
                        b[8].buf, b[9].buf);
    release(b, 10);
    Py_RETURN_NONE;
}

/* ---- expectation propagation over recorded ESKF epochs (``ep_smooth``; NumPy reference: ``ep_smooth_reference``
 * in estimators/_eskf.py) ---- */

/* out (r×c) = A (r×k) · B (k×c). */
static void matmul(const double *A, const double *B, double *out, int r, int k, int c) {
    memset(out, 0, sizeof(double) * r * c);
    for (int i = 0; i < r; i++) {
        double *o = out + i * c;
        for (int l = 0; l < k; l++) {
            const double a = A[i * k + l], *b = B + l * c;
            if (a == 0.0) continue;
            for (int j = 0; j < c; j++) o[j] += a * b[j];
        }
    }
}

/* out (r×c) = A (r×k) · Bᵀ (B: c×k). */
static void matmul_t(const double *A, const double *B, double *out, int r, int k, int c) {
    for (int i = 0; i < r; i++) {
        for (int j = 0; j < c; j++) {
            double s = 0.0;
            for (int l = 0; l < k; l++) s += A[i * k + l] * B[j * k + l];
            out[i * c + j] = s;
        }
    }
}

/* Solve A X = B in place (A: n×n, destroyed; B: n×m, becomes X) by Gaussian elimination with partial
 * pivoting, as LAPACK's gesv. Returns -1 when A is singular. */
static int solve_inplace(double *A, double *B, int n, int m) {
    for (int c = 0; c < n; c++) {
        int piv = c;
        for (int i = c + 1; i < n; i++) {
            if (fabs(A[i * n + c]) > fabs(A[piv * n + c])) piv = i;
        }
        if (A[piv * n + c] == 0.0) return -1;
        if (piv != c) {
            for (int j = 0; j < n; j++) {
                double t = A[c * n + j]; A[c * n + j] = A[piv * n + j]; A[piv * n + j] = t;
            }
            for (int j = 0; j < m; j++) {
                double t = B[c * m + j]; B[c * m + j] = B[piv * m + j]; B[piv * m + j] = t;
            }
        }
        const double inv = 1.0 / A[c * n + c];
        for (int i = c + 1; i < n; i++) {
            const double f = A[i * n + c] * inv;
            if (f == 0.0) continue;
            for (int j = c + 1; j < n; j++) A[i * n + j] -= f * A[c * n + j];
            for (int j = 0; j < m; j++) B[i * m + j] -= f * B[c * m + j];
        }
    }
    for (int c = n - 1; c >= 0; c--) { /* row by row (the same sums in the same order; the inner loop vectorizes) */
        double *b = B + c * m;
        for (int k = c + 1; k < n; k++) {
            const double a = A[c * n + k], *bk = B + k * m;
            for (int j = 0; j < m; j++) b[j] -= a * bk[j];
        }
        const double diag = A[c * n + c];
        for (int j = 0; j < m; j++) b[j] /= diag;
    }
    return 0;
}

PyDoc_STRVAR(ep_smooth_doc,
"ep_smooth(n, m, P_pred, P_post, phi, d, p_pred, v_pred, p_lin, p_wa, of_range, zupt, z, cell, blur, lam, nu,\n"
"          smooth, cov_last, zupt_var, passes, damping, min_mass, newest_only) -> None\n--\n\n"
"EP over n recorded ESKF epochs with m ranges (see Eskf._ep_solve and its NumPy reference\n"
"ep_smooth_reference): per epoch the predicted and updated covariances (n, 15, 15), the transition from the\n"
"previous epoch (n, 15, 15), the filter's own update d = x⁺ ⊖ x⁻ (n, 15), the predicted position and\n"
"velocity (n, 3), the positions to linearize the ranges at (n, 3; overwritten), whether it begins with a\n"
"zero-velocity update (n,); per range its antenna (m, 3), epoch index (m,; non-decreasing), value, cell\n"
"width, blur, and its site (lam, nu: (m,), updated in place). Writes the smoothed error states (n, 15) and the\n"
"newest epoch's covariance (15, 15). Raises ValueError on a singular innovation or prior covariance.");

static PyObject *ep_smooth(PyObject *self, PyObject *args) {
    Py_ssize_t n, m;
    PyObject *o[19];
    double zupt_var, damping, min_mass;
    int passes, newest_only;
    if (!PyArg_ParseTuple(args, "nnOOOOOOOOOOOOOOOOOdiddp", &n, &m, &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6],
                          &o[7], &o[8], &o[9], &o[10], &o[11], &o[12], &o[13], &o[14], &o[15], &o[16], &zupt_var,
                          &passes, &damping, &min_mass, &newest_only))
        return NULL;
    if (n < 1 || m < 0) return PyErr_Format(PyExc_ValueError, "ep_smooth: need n >= 1 epochs, got n=%zd, m=%zd", n, m);
    const Arg spec[17] = {{"P_pred", n * N * N, "d", 0, 0}, {"P_post", n * N * N, "d", 0, 0},
                          {"phi", n * N * N, "d", 0, 0},    {"d", n * N, "d", 0, 0},
                          {"p_pred", n * 3, "d", 0, 0},     {"v_pred", n * 3, "d", 0, 0},
                          {"p_lin", n * 3, "d", 1, 0},      {"p_wa", m * 3, "d", 0, 0},
                          {"of_range", m, "d", 0, 0},       {"zupt", n, "d", 0, 0},
                          {"z", m, "d", 0, 0},              {"cell", m, "d", 0, 0},
                          {"blur", m, "d", 0, 0},           {"lam", m, "d", 1, 0},
                          {"nu", m, "d", 1, 0},             {"smooth", n * N, "d", 1, 0},
                          {"cov_last", N * N, "d", 1, 0}};
    Py_buffer v[17];
    if (acquire(o, spec, 17, v) < 0) return NULL;
    const double *P_pred = v[0].buf, *P_post = v[1].buf, *phi = v[2].buf, *d = v[3].buf, *p_pred = v[4].buf,
                 *v_pred = v[5].buf, *p_wa = v[7].buf, *of_range = v[8].buf, *zupt = v[9].buf, *z = v[10].buf,
                 *cell = v[11].buf, *blur = v[12].buf;
    double *p_lin = v[6].buf, *lam = v[13].buf, *nu = v[14].buf, *smooth = v[15].buf, *cov_last = v[16].buf;

    /* the ranges of epoch k are bounds[k]..bounds[k+1]; the most rows of one epoch */
    Py_ssize_t *bounds = PyMem_Malloc(sizeof(Py_ssize_t) * (n + 1));
    int max_rows = 3;
    if (bounds == NULL) goto nomem;
    for (Py_ssize_t k = 0, j = 0; k <= n; k++) {
        while (j < m && of_range[j] < (double)k) j++;
        bounds[k] = j;
        if (k > 0 && bounds[k] - bounds[k - 1] + 3 > max_rows) max_rows = (int)(bounds[k] - bounds[k - 1] + 3);
    }
    const size_t mat = sizeof(double) * N * N, vec = sizeof(double) * N;
    double *q = PyMem_Malloc(mat * n), *prior = PyMem_Malloc(vec * n), *prior_cov = PyMem_Malloc(mat * n),
           *post = PyMem_Malloc(vec * n), *post_cov = PyMem_Malloc(mat * n),
           *H = PyMem_Malloc(sizeof(double) * max_rows * N), *HP = PyMem_Malloc(sizeof(double) * max_rows * N),
           *S = PyMem_Malloc(sizeof(double) * max_rows * max_rows), *S2 = PyMem_Malloc(sizeof(double) * max_rows * max_rows),
           *SK = PyMem_Malloc(sizeof(double) * max_rows * N), *r_var = PyMem_Malloc(sizeof(double) * max_rows),
           *innov = PyMem_Malloc(sizeof(double) * max_rows);
    if (!q || !prior || !prior_cov || !post || !post_cov || !H || !HP || !S || !S2 || !SK || !r_var || !innov)
        goto nomem_all;
    double M1[N * N], M2[N * N];
    Sparse Phis;
    const char *failure = NULL;
    /* Q_k = P⁻_k − Φ_k P⁺_{k−1} Φ_kᵀ: the process noise the filter added between two epochs */
    for (Py_ssize_t k = 1; k < n; k++) {
        sparsify(phi + k * N * N, &Phis);
        mul_sparse_dense(&Phis, P_post + (k - 1) * N * N, M1);
        mul_dense_sparse_t_sym(M1, &Phis, M2);
        for (int i = 0; i < N * N; i++) q[k * N * N + i] = P_pred[k * N * N + i] - M2[i];
    }
    for (int it = 0; it <= passes && failure == NULL; it++) {
        for (Py_ssize_t k = 0; k < n; k++) { /* the linear Kalman filter with the current sites */
            double *dm = prior + k * N, *pm = prior_cov + k * N * N, *dp = post + k * N, *pp = post_cov + k * N * N;
            if (k == 0) {
                memset(dm, 0, vec);
                memcpy(pm, P_pred, mat);
            } else {
                double t[N];
                for (int i = 0; i < N; i++) t[i] = post[(k - 1) * N + i] - d[(k - 1) * N + i];
                sparsify(phi + k * N * N, &Phis);
                for (int i = 0; i < N; i++) {
                    double s = 0.0;
                    for (int l = Phis.start[i]; l < Phis.start[i + 1]; l++) s += Phis.val[l] * t[Phis.col[l]];
                    dm[i] = s;
                }
                mul_sparse_dense(&Phis, post_cov + (k - 1) * N * N, M1);
                mul_dense_sparse_t_sym(M1, &Phis, pm);
                for (int i = 0; i < N * N; i++) pm[i] += q[k * N * N + i];
            }
            const double *pl = p_lin + 3 * k, *pp0 = p_pred + 3 * k;
            int rows = 0;
            memset(H, 0, sizeof(double) * max_rows * N);
            for (Py_ssize_t j = bounds[k]; j < bounds[k + 1]; j++, rows++) {
                const double dx = pl[0] - p_wa[3 * j], dy = pl[1] - p_wa[3 * j + 1], dz = pl[2] - p_wa[3 * j + 2];
                const double dist = sqrt(dx * dx + dy * dy + dz * dz), u[3] = {dx / dist, dy / dist, dz / dist};
                double *h = H + rows * N + 12;
                h[0] = u[0], h[1] = u[1], h[2] = u[2];
                innov[rows] = nu[j] / lam[j] - dist - (u[0] * (pp0[0] + dm[12] - pl[0]) +
                                                       u[1] * (pp0[1] + dm[13] - pl[1]) +
                                                       u[2] * (pp0[2] + dm[14] - pl[2]));
                r_var[rows] = 1.0 / lam[j];
            }
            if (zupt[k] != 0.0) { /* 0 − (v⁻ + δv) */
                for (int i = 0; i < 3; i++, rows++) {
                    H[rows * N + 6 + i] = 1.0;
                    innov[rows] = -(v_pred[3 * k + i] + dm[6 + i]);
                    r_var[rows] = zupt_var;
                }
            }
            if (rows == 0) { /* every range of the epoch was gated */
                memcpy(dp, dm, vec);
                memcpy(pp, pm, mat);
                continue;
            }
            matmul(H, pm, HP, rows, N, N);       /* H P⁻ */
            matmul_t(HP, H, S, rows, N, rows);   /* H P⁻ Hᵀ + R */
            for (int i = 0; i < rows; i++) S[i * rows + i] += r_var[i];
            memcpy(S2, S, sizeof(double) * rows * rows);
            memcpy(M1, HP, sizeof(double) * rows * N);
            if (solve_inplace(S, M1, rows, N) < 0) { /* M1 = S⁻¹ H P⁻ = Kᵀ */
                failure = "innovation covariance";
                break;
            }
            for (int i = 0; i < N; i++) {
                double s = dm[i];
                for (int r = 0; r < rows; r++) s += M1[r * N + i] * innov[r];
                dp[i] = s;
            }
            /* the Joseph form (I − KH)P⁻(I − KH)ᵀ + KRKᵀ expanded: P⁻ − K·HP⁻ − (K·HP⁻)ᵀ + K·S·Kᵀ, with K = (S⁻¹HP⁻)ᵀ
             * (M1 holds Kᵀ) and S = HP⁻Hᵀ + R (in S2) */
            for (int r = 0; r < rows; r++) {
                for (int c = 0; c < N; c++) {
                    double s = 0.0;
                    for (int l = 0; l < rows; l++) s += S2[r * rows + l] * M1[l * N + c];
                    SK[r * N + c] = s; /* S Kᵀ */
                }
            }
            for (int i = 0; i < N; i++) {
                for (int j = i; j < N; j++) {
                    double s = pm[i * N + j];
                    for (int r = 0; r < rows; r++) {
                        s += M1[r * N + i] * (SK[r * N + j] - HP[r * N + j]) - HP[r * N + i] * M1[r * N + j];
                    }
                    pp[i * N + j] = s;
                    pp[j * N + i] = s;
                }
            }
        }
        if (failure != NULL) break;
        if (newest_only && it == passes) { /* the filtered newest epoch is its smoothed one */
            memcpy(smooth, post, vec * n);
            break;
        }
        /* RTS: C = P⁺_k Φᵀ (P⁻_{k+1})⁻¹, δs_k = δ⁺_k + C(δs_{k+1} − δ⁻_{k+1}), Σs_k = P⁺_k + C(Σs_{k+1} − P⁻_{k+1})Cᵀ;
         * the smoothed covariances overwrite post_cov */
        memcpy(smooth + (n - 1) * N, post + (n - 1) * N, vec);
        for (Py_ssize_t k = n - 2; k >= 0; k--) {
            double C[N * N], t[N], D[N * N];
            sparsify(phi + (k + 1) * N * N, &Phis);
            mul_sparse_dense(&Phis, post_cov + k * N * N, M1); /* Φ P⁺ = (P⁺Φᵀ)ᵀ */
            memcpy(M2, prior_cov + (k + 1) * N * N, mat);
            if (solve_inplace(M2, M1, N, N) < 0) { /* M1 = (P⁻)⁻¹ Φ P⁺ = Cᵀ */
                failure = "predicted covariance";
                break;
            }
            for (int i = 0; i < N; i++) {
                for (int j = 0; j < N; j++) C[i * N + j] = M1[j * N + i];
            }
            for (int i = 0; i < N; i++) t[i] = smooth[(k + 1) * N + i] - prior[(k + 1) * N + i];
            for (int i = 0; i < N; i++) {
                double s = post[k * N + i];
                for (int j = 0; j < N; j++) s += C[i * N + j] * t[j];
                smooth[k * N + i] = s;
            }
            for (int i = 0; i < N * N; i++) D[i] = post_cov[(k + 1) * N * N + i] - prior_cov[(k + 1) * N * N + i];
            matmul(C, D, M2, N, N, N);
            for (int i = 0; i < N; i++) { /* + (C D) Cᵀ, symmetric: the upper triangle, mirrored; M1 holds Cᵀ */
                double s[N];
                for (int j = i; j < N; j++) s[j] = 0.0;
                for (int l = 0; l < N; l++) {
                    const double a = M2[i * N + l], *ct = M1 + l * N;
                    for (int j = i; j < N; j++) s[j] += a * ct[j];
                }
                for (int j = i; j < N; j++) {
                    post_cov[k * N * N + i * N + j] += s[j];
                    if (j != i) post_cov[k * N * N + j * N + i] += s[j];
                }
            }
        }
        if (failure != NULL) break;
        for (Py_ssize_t k = 0; k < n; k++) {
            for (int i = 0; i < 3; i++) p_lin[3 * k + i] = p_pred[3 * k + i] + smooth[k * N + 12 + i];
        }
        if (it == passes) break;
        /* the sites: cavity × cell, moment-matched at the smoothed range marginals, damped */
        for (Py_ssize_t j = 0; j < m; j++) {
            if (!(cell[j] > 0.0)) continue;
            const Py_ssize_t k = (Py_ssize_t)of_range[j];
            const double *pl = p_lin + 3 * k, *sc = post_cov + k * N * N;
            const double dx = pl[0] - p_wa[3 * j], dy = pl[1] - p_wa[3 * j + 1], dz = pl[2] - p_wa[3 * j + 2];
            const double dist = sqrt(dx * dx + dy * dy + dz * dz), g = fmax(dist, 1e-9);
            const double u[3] = {dx / g, dy / g, dz / g};
            double var = 0.0;
            for (int a = 0; a < 3; a++) {
                for (int b = 0; b < 3; b++) var += u[a] * sc[(12 + a) * N + 12 + b] * u[b];
            }
            const double lam_cav = 1.0 / var - lam[j];
            if (!(lam_cav > 1e-12)) continue;
            const double v_c = 1.0 / lam_cav, m_c = v_c * (dist / var - nu[j]);
            double m_t, v_t;
            if (!cell_moments(m_c, v_c, z[j], cell[j], blur[j], min_mass, &m_t, &v_t)) continue;
            const double lam_new = fmax(1.0 / v_t - 1.0 / v_c, 1e-6);
            lam[j] = (1.0 - damping) * lam[j] + damping * lam_new;
            nu[j] = (1.0 - damping) * nu[j] + damping * (m_t / v_t - m_c / v_c);
        }
    }
    if (failure == NULL) memcpy(cov_last, post_cov + (n - 1) * N * N, mat);
    PyMem_Free(bounds), PyMem_Free(q), PyMem_Free(prior), PyMem_Free(prior_cov), PyMem_Free(post);
    PyMem_Free(post_cov), PyMem_Free(H), PyMem_Free(HP), PyMem_Free(S), PyMem_Free(S2), PyMem_Free(SK);
    PyMem_Free(r_var), PyMem_Free(innov);
    release(v, 17);
    if (failure != NULL) return PyErr_Format(PyExc_ValueError, "ep_smooth: singular %s", failure);
    Py_RETURN_NONE;
nomem_all:
    PyMem_Free(q), PyMem_Free(prior), PyMem_Free(prior_cov), PyMem_Free(post), PyMem_Free(post_cov);
    PyMem_Free(H), PyMem_Free(HP), PyMem_Free(S), PyMem_Free(S2), PyMem_Free(SK), PyMem_Free(r_var), PyMem_Free(innov);
nomem:
    PyMem_Free(bounds);
    release(v, 17);
    return PyErr_NoMemory();
}

PyDoc_STRVAR(stacked_update_doc,
"stacked_update(P, dx, H, cols, R, r, gate) -> float\n--\n\n"
"One vector Kalman update of the (n, n) covariance P in place, Joseph form: K = P Hᵀ S⁻¹, S = H P Hᵀ + R,\n"
"P ← (I − KH) P (I − KH)ᵀ + K R Kᵀ (symmetrized), dx (n,) ← K r. H (m, k) holds the nonzero columns cols (k,\n"
"float64 indices) of the (m, n) measurement matrix; R (m, m), r (m,). Returns the NIS rᵀS⁻¹r; when gate >= 0 and\n"
"NIS / m exceeds it, or S is not positive definite (then NaN), P and dx are left as they were.");

static PyObject *stacked_update(PyObject *self, PyObject *args) {
    PyObject *o[6];
    double gate;
    if (!PyArg_ParseTuple(args, "OOOOOOd", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &gate)) return NULL;
    Py_buffer shape[2];
    for (int i = 0; i < 2; i++) { /* n from dx, m from r: the other sizes follow */
        if (PyObject_GetBuffer(o[i == 0 ? 1 : 5], &shape[i], PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0) {
            if (i) PyBuffer_Release(&shape[0]);
            return NULL;
        }
    }
    const Py_ssize_t n = shape[0].len / (Py_ssize_t)sizeof(double), m = shape[1].len / (Py_ssize_t)sizeof(double);
    PyBuffer_Release(&shape[0]);
    PyBuffer_Release(&shape[1]);
    Py_buffer cb;
    if (PyObject_GetBuffer(o[3], &cb, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0) return NULL;
    const Py_ssize_t k = cb.len / (Py_ssize_t)sizeof(double);
    PyBuffer_Release(&cb);
    if (n < 1 || n > 64 || m < 1 || m > 128 || k < 1 || k > n) {
        PyErr_Format(PyExc_ValueError, "stacked_update: expected 1..64 states, 1..128 rows and 1..n columns, got %zd, "
                     "%zd and %zd", n, m, k);
        return NULL;
    }
    const Arg spec[6] = {{"P", n * n, "d", 1, 0}, {"dx", n, "d", 1, 0}, {"H", m * k, "d", 0, 0},
                         {"cols", k, "d", 0, 0},  {"R", m * m, "d", 0, 0}, {"r", m, "d", 0, 0}};
    Py_buffer b[6];
    if (acquire(o, spec, 6, b) < 0) return NULL;
    double *P = b[0].buf, *dx = b[1].buf;
    const double *H = b[2].buf, *colsf = b[3].buf, *R = b[4].buf, *r = b[5].buf;
    int col[64];
    for (Py_ssize_t l = 0; l < k; l++) {
        col[l] = (int)colsf[l];
        if (colsf[l] != col[l] || col[l] < 0 || col[l] >= n) {
            release(b, 6);
            PyErr_Format(PyExc_ValueError, "stacked_update: column %zd is %g, not an index 0..%zd", l, colsf[l], n - 1);
            return NULL;
        }
    }
    const Py_ssize_t w = n + 1; /* columns of X = S⁻¹ [H P | r] */
    double *buf = malloc(sizeof(double) * (size_t)(n * m + m * m + m * w + 3 * n * n + n * m));
    if (buf == NULL) {
        release(b, 6);
        return PyErr_NoMemory();
    }
    double *PHt = buf, *S = PHt + n * m, *X = S + m * m, *A = X + m * w, *T = A + n * n, *Pn = T + n * n,
           *KR = Pn + n * n;
    for (Py_ssize_t i = 0; i < n; i++) /* P Hᵀ (n, m) over H's nonzero columns */
        for (Py_ssize_t j = 0; j < m; j++) {
            double v = 0.0;
            for (Py_ssize_t l = 0; l < k; l++) v += P[i * n + col[l]] * H[j * k + l];
            PHt[i * m + j] = v;
        }
    for (Py_ssize_t a = 0; a < m; a++) /* S = H (P Hᵀ) + R */
        for (Py_ssize_t c = 0; c < m; c++) {
            double v = R[a * m + c];
            for (Py_ssize_t l = 0; l < k; l++) v += H[a * k + l] * PHt[col[l] * m + c];
            S[a * m + c] = v;
        }
    double nis = NAN;
    int ok = 1;
    for (Py_ssize_t j = 0; j < m && ok; j++) { /* Cholesky S = L Lᵀ, L in the lower triangle of S */
        for (Py_ssize_t i = j; i < m; i++) {
            double v = 0.5 * (S[i * m + j] + S[j * m + i]);
            for (Py_ssize_t q = 0; q < j; q++) v -= S[i * m + q] * S[j * m + q];
            if (i == j) {
                if (!(v > 0.0)) {
                    ok = 0;
                    break;
                }
                S[j * m + j] = sqrt(v);
            } else {
                S[i * m + j] = v / S[j * m + j];
            }
        }
    }
    if (ok) {
        for (Py_ssize_t a = 0; a < m; a++) { /* X = S⁻¹ [(P Hᵀ)ᵀ | r] by forward and back substitution */
            for (Py_ssize_t i = 0; i < n; i++) X[a * w + i] = PHt[i * m + a];
            X[a * w + n] = r[a];
        }
        for (Py_ssize_t c = 0; c < w; c++) {
            for (Py_ssize_t a = 0; a < m; a++) {
                double v = X[a * w + c];
                for (Py_ssize_t q = 0; q < a; q++) v -= S[a * m + q] * X[q * w + c];
                X[a * w + c] = v / S[a * m + a];
            }
            for (Py_ssize_t a = m - 1; a >= 0; a--) {
                double v = X[a * w + c];
                for (Py_ssize_t q = a + 1; q < m; q++) v -= S[q * m + a] * X[q * w + c];
                X[a * w + c] = v / S[a * m + a];
            }
        }
        nis = 0.0;
        for (Py_ssize_t a = 0; a < m; a++) nis += r[a] * X[a * w + n];
        ok = !(gate >= 0.0 && nis / (double)m > gate);
    }
    if (ok) { /* K = Xᵀ (n, m): K[i][a] = X[a][i] */
        for (Py_ssize_t i = 0; i < n; i++) {
            double v = 0.0;
            for (Py_ssize_t a = 0; a < m; a++) v += X[a * w + i] * r[a];
            dx[i] = v;
        }
        for (Py_ssize_t i = 0; i < n; i++) { /* A = I − K H over H's columns */
            for (Py_ssize_t j = 0; j < n; j++) A[i * n + j] = i == j ? 1.0 : 0.0;
            for (Py_ssize_t l = 0; l < k; l++) {
                double v = 0.0;
                for (Py_ssize_t a = 0; a < m; a++) v += X[a * w + i] * H[a * k + l];
                A[i * n + col[l]] -= v;
            }
        }
        for (Py_ssize_t i = 0; i < n; i++) /* T = A P */
            for (Py_ssize_t j = 0; j < n; j++) {
                double v = 0.0;
                for (Py_ssize_t q = 0; q < n; q++) v += A[i * n + q] * P[q * n + j];
                T[i * n + j] = v;
            }
        for (Py_ssize_t i = 0; i < n; i++) /* K R (n, m) */
            for (Py_ssize_t c = 0; c < m; c++) {
                double v = 0.0;
                for (Py_ssize_t a = 0; a < m; a++) v += X[a * w + i] * R[a * m + c];
                KR[i * m + c] = v;
            }
        for (Py_ssize_t i = 0; i < n; i++) /* T Aᵀ + K R Kᵀ */
            for (Py_ssize_t j = 0; j < n; j++) {
                double v = 0.0;
                for (Py_ssize_t q = 0; q < n; q++) v += T[i * n + q] * A[j * n + q];
                for (Py_ssize_t a = 0; a < m; a++) v += KR[i * m + a] * X[a * w + j];
                Pn[i * n + j] = v;
            }
        for (Py_ssize_t i = 0; i < n; i++)
            for (Py_ssize_t j = 0; j < n; j++) P[i * n + j] = 0.5 * (Pn[i * n + j] + Pn[j * n + i]);
    }
    free(buf);
    release(b, 6);
    return PyFloat_FromDouble(nis);
}

static PyMethodDef methods[] = {
    {"eskf_propagate", eskf_propagate, METH_VARARGS, eskf_propagate_doc},
    {"eskf_propagate_batch", eskf_propagate_batch, METH_VARARGS, eskf_propagate_batch_doc},
    {"eskf_propagate_covariance", eskf_propagate_covariance, METH_VARARGS, eskf_propagate_covariance_doc},
    {"eskf_range_update", eskf_range_update, METH_VARARGS, eskf_range_update_doc},
    {"eskf_inject", eskf_inject, METH_VARARGS, eskf_inject_doc},
    {"eskf_range_geometry", eskf_range_geometry, METH_VARARGS, eskf_range_geometry_doc},
    {"eskf_range_fuse", eskf_range_fuse, METH_VARARGS, eskf_range_fuse_doc},
    {"eskf_range_cell", eskf_range_cell, METH_VARARGS, eskf_range_cell_doc},
    {"rest_spreads", rest_spreads, METH_VARARGS, rest_spreads_doc},
    {"ring_put", ring_put, METH_VARARGS, ring_put_doc},
    {"all_finite", all_finite, METH_VARARGS, all_finite_doc},
    {"geometric_thrusts", geometric_thrusts, METH_VARARGS, geometric_thrusts_doc},
    {"geometric_thrusts_batch", geometric_thrusts_batch, METH_VARARGS, geometric_thrusts_batch_doc},
    {"observation", observation, METH_VARARGS, observation_doc},
    {"observation_batch", observation_batch, METH_VARARGS, observation_batch_doc},
    {"ep_smooth", ep_smooth, METH_VARARGS, ep_smooth_doc},
    {"stacked_update", stacked_update, METH_VARARGS, stacked_update_doc},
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
