/*
 * Batched numerical kernels of the planning step: whole-body forward kinematics and input
 * matrix B(theta), and the disturbance-aware DARE of Theorem 1.
 *
 * Why compiled: one control step evaluates a dozen candidates (a thousand in batched
 * experiments) with 6x6 algebra; in numpy every tiny matrix operation costs a microsecond of
 * dispatch. Here each element is a straight loop over fixed-size arrays.
 *
 * The kernels know no robot: the kinematic chain (joint placements and axes) is read from the
 * model file by urdf.py and passed in (see kinematics.py), and all arguments are validated
 * in Python before they reach this file. Arrays arrive as C-contiguous float64 buffers.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#define NX 6      /* state dimension: EE pose [x y z roll pitch yaw] */
#define MAX_NJ 16 /* chain joints */
#define MAX_NU 17 /* inputs */

/* ---------------------------------------------------------------- small linear algebra */

/* C = A(3x3) B(3x3) */
static void mat3_mul(const double *A, const double *B, double *C) {
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            C[3 * i + j] = A[3 * i] * B[j] + A[3 * i + 1] * B[3 + j] + A[3 * i + 2] * B[6 + j];
}

static int is_identity3(const double *A) {
    return A[0] == 1.0 && A[4] == 1.0 && A[8] == 1.0 && A[1] == 0.0 && A[2] == 0.0 &&
           A[3] == 0.0 && A[5] == 0.0 && A[6] == 0.0 && A[7] == 0.0;
}

/* Rotation by angle q about the unit axis a (Rodrigues). */
static void axis_angle(const double *a, double q, double *R) {
    double c = cos(q), s = sin(q), t = 1.0 - c;
    double x = a[0], y = a[1], z = a[2];
    R[0] = t * x * x + c;     R[1] = t * x * y - s * z; R[2] = t * x * z + s * y;
    R[3] = t * x * y + s * z; R[4] = t * y * y + c;     R[5] = t * y * z - s * x;
    R[6] = t * x * z - s * y; R[7] = t * y * z + s * x; R[8] = t * z * z + c;
}

/* R = F * Rot(a, q). Joint axes are principal axes in practice: then only two columns of F
 * mix, 12 flops instead of a Rodrigues matrix and a 3x3 product. */
static void rotate_about(const double *F, const double *a, double q, double *scratch, double *R) {
    int k = -1;
    if (a[1] == 0.0 && a[2] == 0.0 && a[0] == 1.0) k = 0;
    else if (a[0] == 0.0 && a[2] == 0.0 && a[1] == 1.0) k = 1;
    else if (a[0] == 0.0 && a[1] == 0.0 && a[2] == 1.0) k = 2;
    if (k < 0) {
        axis_angle(a, q, scratch);
        mat3_mul(F, scratch, R);
        return;
    }
    /* columns i, j follow k cyclically: Rot_k(q) rotates e_i toward e_j */
    int i = (k + 1) % 3, j = (k + 2) % 3;
    double c = cos(q), s = sin(q);
    for (int r = 0; r < 3; r++) {
        double fi = F[3 * r + i], fj = F[3 * r + j];
        R[3 * r + k] = F[3 * r + k];
        R[3 * r + i] = c * fi + s * fj;
        R[3 * r + j] = -s * fi + c * fj;
    }
}

/* ---------------------------------------------------------------- kinematics */

/*
 * Forward kinematics and input matrix of one configuration.
 *
 * placements: nj x 12 (R row-major, then p) transform from the previous joint's moving frame
 * to joint i's frame at zero angle; axes: nj x 3 unit axes in the joint frames; tip: 12, the
 * end-effector frame in the last joint's moving frame. Joint 0 is the base heading phi, about
 * a vertical axis through the base origin, so positions come out in the frame Xi.
 *
 * pose: [p_xi (3), roll, pitch, yaw] (Z-Y-X Euler); B: 6 x (nj + 1), the first column the
 * differential-drive column dt*[cos phi, sin phi, 0, 0, 0, 0], then dt * d pose / d theta.
 * Returns 0, or 1 when |cos pitch| < cos_pitch_min (Euler rates undefined).
 */
static int chain_one(const double *placements, const double *axes, const double *tip, int nj,
                     const double *theta, double dt, double cos_pitch_min,
                     double *pose, double *B) {
    double R[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1}, p[3] = {0, 0, 0};
    double origin[MAX_NJ][3], axis_w[MAX_NJ][3];
    double Rtmp[9], Rq[9];
    for (int i = 0; i < nj; i++) {
        const double *Pl = placements + 12 * i;
        /* frame of joint i = current frame * placement */
        for (int r = 0; r < 3; r++)
            p[r] += R[3 * r] * Pl[9] + R[3 * r + 1] * Pl[10] + R[3 * r + 2] * Pl[11];
        if (is_identity3(Pl)) memcpy(Rtmp, R, sizeof Rtmp);  /* URDF origins with rpy 0 */
        else mat3_mul(R, Pl, Rtmp);
        const double *a = axes + 3 * i;
        for (int r = 0; r < 3; r++) {
            origin[i][r] = p[r];
            axis_w[i][r] = Rtmp[3 * r] * a[0] + Rtmp[3 * r + 1] * a[1] + Rtmp[3 * r + 2] * a[2];
        }
        rotate_about(Rtmp, a, theta[i], Rq, R);
    }
    for (int r = 0; r < 3; r++)
        p[r] += R[3 * r] * tip[9] + R[3 * r + 1] * tip[10] + R[3 * r + 2] * tip[11];
    mat3_mul(R, tip, Rtmp);
    memcpy(R, Rtmp, sizeof R);

    /* Z-Y-X Euler angles, as pinocchio.rpy.matrixToRpy away from pitch = +-pi/2 */
    double cp = sqrt(R[0] * R[0] + R[3] * R[3]);
    double pitch = atan2(-R[6], cp);
    double yaw = atan2(R[3], R[0]);
    double roll = atan2(R[7], R[8]);
    pose[0] = p[0]; pose[1] = p[1]; pose[2] = p[2];
    pose[3] = roll; pose[4] = pitch; pose[5] = yaw;

    int nu = nj + 1;
    double phi = theta[0];
    memset(B, 0, sizeof(double) * NX * nu);
    B[0] = dt * cos(phi);
    B[nu] = dt * sin(phi);
    if (cp < cos_pitch_min) {
        return 1;
    }
    /* angular velocity (world) -> Z-Y-X Euler rates; cos/sin of yaw and pitch read off R */
    double cy = R[0] / cp, sy = R[3] / cp, sp = -R[6];
    for (int i = 0; i < nj; i++) {
        double dx = p[0] - origin[i][0], dy = p[1] - origin[i][1], dz = p[2] - origin[i][2];
        const double *w = axis_w[i];
        double lin[3] = {w[1] * dz - w[2] * dy, w[2] * dx - w[0] * dz, w[0] * dy - w[1] * dx};
        double t = (cy * w[0] + sy * w[1]) / cp;
        double rates[3] = {t, -sy * w[0] + cy * w[1], w[2] + sp * t};
        for (int r = 0; r < 3; r++) {
            B[nu * r + i + 1] = dt * lin[r];
            B[nu * (r + 3) + i + 1] = dt * rates[r];
        }
    }
    return 0;
}

static int check_len(Py_buffer *b, Py_ssize_t n_doubles, const char *name) {
    if (b->len != n_doubles * (Py_ssize_t)sizeof(double)) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd float64 values, got %zd bytes", name,
                     n_doubles, b->len);
        return 0;
    }
    return 1;
}

static PyObject *chain_fk(PyObject *self, PyObject *args) {
    Py_buffer placements, axes, tip, theta, pose, B, status;
    int nj;
    Py_ssize_t m;
    double dt, cos_pitch_min;
    if (!PyArg_ParseTuple(args, "y*y*y*iny*ddw*w*w*", &placements, &axes, &tip, &nj, &m, &theta,
                          &dt, &cos_pitch_min, &pose, &B, &status))
        return NULL;
    PyObject *result = NULL;
    if (nj < 1 || nj > MAX_NJ) {
        PyErr_Format(PyExc_ValueError, "chain of %d joints: expected 1..%d", nj, MAX_NJ);
        goto done;
    }
    if (!check_len(&placements, 12 * nj, "placements") || !check_len(&axes, 3 * nj, "axes") ||
        !check_len(&tip, 12, "tip") || !check_len(&theta, m * nj, "theta") ||
        !check_len(&pose, m * NX, "pose") || !check_len(&B, m * NX * (nj + 1), "B"))
        goto done;
    if (status.len != m) {
        PyErr_SetString(PyExc_ValueError, "status: expected one byte per configuration");
        goto done;
    }
    {
        const double *pl = placements.buf, *ax = axes.buf, *tp = tip.buf, *th = theta.buf;
        double *po = pose.buf, *Bo = B.buf;
        unsigned char *st = status.buf;
        Py_ssize_t locked = 0;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t i = 0; i < m; i++) {
            st[i] = (unsigned char)chain_one(pl, ax, tp, nj, th + i * nj, dt, cos_pitch_min,
                                             po + i * NX, Bo + i * NX * (nj + 1));
            locked += st[i];
        }
        Py_END_ALLOW_THREADS
        result = PyLong_FromSsize_t(locked);
    }
done:
    PyBuffer_Release(&placements); PyBuffer_Release(&axes); PyBuffer_Release(&tip);
    PyBuffer_Release(&theta); PyBuffer_Release(&pose); PyBuffer_Release(&B);
    PyBuffer_Release(&status);
    return result;
}

/* ---------------------------------------------------------------- disturbance-aware DARE */

/*
 * Theorem 1, evaluated in coordinates where the input acts as the identity.
 *
 * With G = B R^-1 B^T = V V^T (Cholesky) and e~ = V^-1 e, the error dynamics become
 * e~' = e~ + B~ u + d~ with B~ R^-1 B~^T = I. Writing P~ = V^T P V, p~ = V^T p, Q~ = V^T Q V,
 * d~ = V^-1 d, S~ = V^-1 S V^-T (S = D Sigma D^T), the Woodbury identity turns the paper's
 * recursion (P'BM = I - W, BM = G W, W = (I + P'G)^-1) into
 *   Y = (I + P~')^-1,   P~ = Q~ + I - Y,   g~ = P~'d~ + p~',   p~ = Y g~,
 *   c = c' + d~^T P~' d~ + 2 d~^T p~' + tr(P~' S~) - g~^T p~,
 *   u*(0) = -R^-1 B^T V^-T (Y P~' e~0 + p~(0)),
 * and J* = e~0^T P~(0) e~0 + 2 e~0^T p~(0) + c(0) (quadratic forms are invariant). One SPD
 * 6x6 inverse per step, no pivoting (I + P~' >= I), so candidates run LANES at a time, one
 * per SIMD lane. A block with a G too close to singular for V^-1 (a pivot below 1e-6 of
 * G's largest diagonal entry: an arm singularity) takes dare_block_singular instead.
 */
#define LANES 8
#define FOR_LANES for (int l = 0; l < LANES; l++)
#define IX(i, j) ((i) * NX + (j))

/* One block of LANES candidates, lane-major ("structure of arrays"). */
typedef struct {
    double B[NX * MAX_NU][LANES];
    double e0[NX][LANES];
    double cH[LANES];
    const double *d[LANES]; /* H x 6 reference steps of each lane's trial */
} BlockIn;

typedef struct {
    int want_P; /* also return P(0) (solve_dare does, candidate scoring does not) */
    double J[LANES];
    double u0[MAX_NU][LANES];
    double P0[NX * NX][LANES];
    double p0[NX][LANES];
    double c0[LANES];
} BlockOut;

typedef struct {
    int nu, H;
    const double *Q, *Rinv, *S;
} Weights;

/* Lower Cholesky factor of SPD 6x6 matrices, one per lane; returns a lane mask of pivots
 * that were not above tol times the matrix's largest diagonal entry. */
static inline unsigned chol6(const double (*A)[LANES], double (*Lo)[LANES], double tol) {
    double scale[LANES];
    unsigned bad = 0;
    FOR_LANES {
        double mx = 0.0;
        for (int i = 0; i < NX; i++) mx = A[IX(i, i)][l] > mx ? A[IX(i, i)][l] : mx;
        scale[l] = tol * mx;
    }
    for (int j = 0; j < NX; j++) {
        double inv[LANES];
        FOR_LANES {
            double s = A[IX(j, j)][l];
            for (int k = 0; k < j; k++) s -= Lo[IX(j, k)][l] * Lo[IX(j, k)][l];
            bad |= (s > scale[l] ? 0u : 1u) << l;
            double root = sqrt(s > scale[l] ? s : scale[l] + 1e-300);
            Lo[IX(j, j)][l] = root;
            inv[l] = 1.0 / root;
        }
        for (int i = j + 1; i < NX; i++) {
            FOR_LANES {
                double s = A[IX(i, j)][l];
                for (int k = 0; k < j; k++) s -= Lo[IX(i, k)][l] * Lo[IX(j, k)][l];
                Lo[IX(i, j)][l] = s * inv[l];
            }
        }
    }
    return bad;
}

/* Inverse of a lower-triangular 6x6 matrix per lane (lower triangle only). */
static inline void tri_inv6(const double (*Lo)[LANES], double (*Li)[LANES]) {
    for (int j = 0; j < NX; j++) {
        FOR_LANES Li[IX(j, j)][l] = 1.0 / Lo[IX(j, j)][l];
        for (int i = j + 1; i < NX; i++) {
            double s[LANES] = {0};
            for (int k = j; k < i; k++) FOR_LANES s[l] += Lo[IX(i, k)][l] * Li[IX(k, j)][l];
            FOR_LANES Li[IX(i, j)][l] = -s[l] / Lo[IX(i, i)][l];
        }
    }
}

/* T1 = B R^-1 (R^-1 is shared: its zeros are skipped) and G = T1 B^T, per lane. */
static inline void input_gram(const BlockIn *in, const Weights *w, double (*T1)[LANES],
                              double (*G)[LANES]) {
    const int nu = w->nu;
    const double (*Bl)[LANES] = in->B;
    for (int i = 0; i < NX; i++)
        for (int j = 0; j < nu; j++) {
            double s[LANES] = {0};
            for (int k = 0; k < nu; k++) {
                double r = w->Rinv[nu * k + j];
                if (r != 0.0) FOR_LANES s[l] += Bl[nu * i + k][l] * r;
            }
            FOR_LANES T1[nu * i + j][l] = s[l];
        }
    for (int i = 0; i < NX; i++)
        for (int j = 0; j <= i; j++) {
            double s[LANES] = {0};
            for (int k = 0; k < nu; k++) FOR_LANES s[l] += T1[nu * i + k][l] * Bl[nu * j + k][l];
            FOR_LANES { G[IX(i, j)][l] = s[l]; G[IX(j, i)][l] = s[l]; }
        }
}

/* Both DARE paths end alike: u*(0) = -T1^T v and J* = e0^T P e0 + 2 e0^T p + c, written
 * to out with c(0) (P, p and e0 in the same coordinates; v already in the world's). */
static inline void finish_block(int nu, const double (*T1)[LANES], const double (*v)[LANES],
                                const double (*P)[LANES], const double (*p)[LANES],
                                const double *c, const double (*e0)[LANES], BlockOut *out) {
    for (int j = 0; j < nu; j++) {
        double acc[LANES] = {0};
        for (int i = 0; i < NX; i++) FOR_LANES acc[l] += T1[nu * i + j][l] * v[i][l];
        FOR_LANES out->u0[j][l] = -acc[l];
    }
    FOR_LANES { out->J[l] = c[l]; out->c0[l] = c[l]; }
    for (int i = 0; i < NX; i++) {
        double acc[LANES];
        FOR_LANES acc[l] = 2.0 * p[i][l];
        for (int j = 0; j < NX; j++) FOR_LANES acc[l] += P[IX(i, j)][l] * e0[j][l];
        FOR_LANES out->J[l] += e0[i][l] * acc[l];
    }
}

/*
 * The fallback for a block with a (near-)singular G: the same recursion through
 * P' = L L^T and F = I + L^T G L = C C^T (W P' = L F^-1 L^T = Z Z^T, Z = L C^-T), which never
 * divides by G. About twice the arithmetic of the fast path, used only at arm singularities.
 */

/* Lower Cholesky factor of a PSD 6x6 matrix per lane; pivots below tol give zero columns. */
static inline void chol6_psd(const double (*A)[LANES], double (*Lo)[LANES], double tol) {
    for (int j = 0; j < NX; j++) {
        double inv[LANES];
        FOR_LANES {
            double s = A[IX(j, j)][l];
            for (int k = 0; k < j; k++) s -= Lo[IX(j, k)][l] * Lo[IX(j, k)][l];
            double ok = s > tol ? 1.0 : 0.0;
            double root = sqrt(s > tol ? s : 1.0);
            Lo[IX(j, j)][l] = ok * root;
            inv[l] = ok / root;
        }
        for (int i = j + 1; i < NX; i++) {
            FOR_LANES {
                double s = A[IX(i, j)][l];
                for (int k = 0; k < j; k++) s -= Lo[IX(i, k)][l] * Lo[IX(j, k)][l];
                Lo[IX(i, j)][l] = s * inv[l];
            }
        }
        for (int i = 0; i < j; i++) FOR_LANES Lo[IX(i, j)][l] = 0.0;
    }
}

static void dare_block_singular(const BlockIn *in, const Weights *w,
                                const double (*T1)[LANES], const double (*G)[LANES],
                                BlockOut *out) {
    const int nu = w->nu, H = w->H;
    const double (*e0)[LANES] = in->e0;
    double P[NX * NX][LANES], p[NX][LANES], c[LANES];
    double Lo[NX * NX][LANES], X[NX * NX][LANES], F[NX * NX][LANES], C[NX * NX][LANES];
    double Z[NX * NX][LANES], y[NX][LANES];
    FOR_LANES c[l] = in->cH[l];

    double qmax = 0.0;
    for (int i = 0; i < NX * NX; i++) {
        FOR_LANES P[i][l] = w->Q[i];
        if (fabs(w->Q[i]) > qmax) qmax = fabs(w->Q[i]);
    }
    const double tol = 1e-13 * (qmax > 0.0 ? qmax : 1.0);
    for (int i = 0; i < NX; i++) FOR_LANES p[i][l] = 0.0;

    for (int k = H - 1; k >= 0; k--) {
        double dk[NX][LANES], g[NX][LANES], h[NX][LANES], t[NX][LANES];
        double dPd[LANES] = {0}, dp[LANES] = {0}, trPS[LANES] = {0}, hp[LANES] = {0};
        for (int i = 0; i < NX; i++)
            FOR_LANES dk[i][l] = in->d[l][k * NX + i];
        /* g = P'd + p' */
        for (int i = 0; i < NX; i++) {
            double s[LANES] = {0};
            for (int j = 0; j < NX; j++) FOR_LANES s[l] += P[IX(i, j)][l] * dk[j][l];
            FOR_LANES { dPd[l] += dk[i][l] * s[l]; dp[l] += dk[i][l] * p[i][l]; }
            FOR_LANES g[i][l] = s[l] + p[i][l];
        }
        for (int i = 0; i < NX * NX; i++) {
            double sv = w->S[i];
            if (sv != 0.0) FOR_LANES trPS[l] += P[i][l] * sv;  /* S symmetric */
        }
        chol6_psd((const double (*)[LANES])P, Lo, tol);
        /* X = G L, F = I + L^T X (lower half is enough for the factorization) */
        for (int i = 0; i < NX; i++)
            for (int j = 0; j < NX; j++) {
                double s[LANES] = {0};
                for (int q = j; q < NX; q++) FOR_LANES s[l] += G[IX(i, q)][l] * Lo[IX(q, j)][l];
                FOR_LANES X[IX(i, j)][l] = s[l];
            }
        for (int i = 0; i < NX; i++)
            for (int j = 0; j <= i; j++) {
                double s[LANES];
                FOR_LANES s[l] = i == j ? 1.0 : 0.0;
                for (int q = i; q < NX; q++) FOR_LANES s[l] += Lo[IX(q, i)][l] * X[IX(q, j)][l];
                FOR_LANES F[IX(i, j)][l] = s[l];
            }
        chol6_psd((const double (*)[LANES])F, C, 0.5);  /* F >= I */
        /* Z = L C^-T: row r of Z solves C z = L[r, :]^T */
        for (int r = 0; r < NX; r++)
            for (int j = 0; j < NX; j++) {
                double s[LANES];
                FOR_LANES s[l] = Lo[IX(r, j)][l];
                for (int q = 0; q < j; q++) FOR_LANES s[l] -= C[IX(j, q)][l] * Z[IX(r, q)][l];
                FOR_LANES Z[IX(r, j)][l] = s[l] / C[IX(j, j)][l];
            }
        /* p = g - L F^-1 L^T G g */
        for (int i = 0; i < NX; i++) {
            double s[LANES] = {0};
            for (int j = 0; j < NX; j++) FOR_LANES s[l] += G[IX(i, j)][l] * g[j][l];
            FOR_LANES h[i][l] = s[l];
        }
        for (int i = 0; i < NX; i++) {
            double s[LANES] = {0};
            for (int q = i; q < NX; q++) FOR_LANES s[l] += Lo[IX(q, i)][l] * h[q][l];
            FOR_LANES t[i][l] = s[l];
        }
        for (int i = 0; i < NX; i++) {  /* C w = t */
            for (int q = 0; q < i; q++) FOR_LANES t[i][l] -= C[IX(i, q)][l] * t[q][l];
            FOR_LANES t[i][l] /= C[IX(i, i)][l];
        }
        for (int i = NX - 1; i >= 0; i--) {  /* C^T v = w */
            for (int q = i + 1; q < NX; q++) FOR_LANES t[i][l] -= C[IX(q, i)][l] * t[q][l];
            FOR_LANES t[i][l] /= C[IX(i, i)][l];
        }
        for (int i = 0; i < NX; i++) {
            double s[LANES] = {0};
            for (int q = 0; q <= i; q++) FOR_LANES s[l] += Lo[IX(i, q)][l] * t[q][l];
            FOR_LANES { p[i][l] = g[i][l] - s[l]; hp[l] += h[i][l] * p[i][l]; }
        }
        FOR_LANES c[l] += dPd[l] + 2.0 * dp[l] + trPS[l] - hp[l];
        if (k == 0) {  /* y = Z Z^T e0 + p */
            double ze[NX][LANES];
            for (int j = 0; j < NX; j++) {
                double s[LANES] = {0};
                for (int i = 0; i < NX; i++) FOR_LANES s[l] += Z[IX(i, j)][l] * e0[i][l];
                FOR_LANES ze[j][l] = s[l];
            }
            for (int i = 0; i < NX; i++) {
                double s[LANES];
                FOR_LANES s[l] = p[i][l];
                for (int j = 0; j < NX; j++) FOR_LANES s[l] += Z[IX(i, j)][l] * ze[j][l];
                FOR_LANES y[i][l] = s[l];
            }
        }
        /* P = Q + Z Z^T */
        for (int i = 0; i < NX; i++)
            for (int j = 0; j <= i; j++) {
                double s[LANES];
                FOR_LANES s[l] = w->Q[IX(i, j)];
                for (int q = 0; q < NX; q++) FOR_LANES s[l] += Z[IX(i, q)][l] * Z[IX(j, q)][l];
                FOR_LANES { P[IX(i, j)][l] = s[l]; P[IX(j, i)][l] = s[l]; }
            }
    }

    finish_block(nu, T1, y, (const double (*)[LANES])P, (const double (*)[LANES])p, c, e0, out);
    if (out->want_P) memcpy(out->P0, P, sizeof P);
    memcpy(out->p0, p, sizeof p);
}

#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__)
__attribute__((target_clones("arch=x86-64-v3", "default")))
#endif
static void dare_block(const BlockIn *in, const Weights *w, BlockOut *out) {
    const int nu = w->nu, H = w->H;
    double T1[NX * MAX_NU][LANES], G[NX * NX][LANES], V[NX * NX][LANES], Vi[NX * NX][LANES];
    double Qt[NX * NX][LANES], St[NX * NX][LANES], M[NX * NX][LANES];
    double P[NX * NX][LANES], p[NX][LANES], c[LANES], e[NX][LANES];
    double Lo[NX * NX][LANES], Li[NX * NX][LANES], Y[NX * NX][LANES], y[NX][LANES];

    input_gram(in, w, T1, G);
    if (chol6((const double (*)[LANES])G, V, 1e-6)) {
        dare_block_singular(in, w, (const double (*)[LANES])T1, (const double (*)[LANES])G, out);
        return;
    }
    tri_inv6((const double (*)[LANES])V, Vi);

    /* Q~ = V^T Q V via M = Q V (Q shared, V lower) */
    for (int i = 0; i < NX; i++)
        for (int j = 0; j < NX; j++) {
            double s[LANES] = {0};
            for (int k = j; k < NX; k++) {
                double q = w->Q[IX(i, k)];
                if (q != 0.0) FOR_LANES s[l] += q * V[IX(k, j)][l];
            }
            FOR_LANES M[IX(i, j)][l] = s[l];
        }
    for (int i = 0; i < NX; i++)
        for (int j = 0; j <= i; j++) {
            double s[LANES] = {0};
            for (int k = i; k < NX; k++) FOR_LANES s[l] += V[IX(k, i)][l] * M[IX(k, j)][l];
            FOR_LANES { Qt[IX(i, j)][l] = s[l]; Qt[IX(j, i)][l] = s[l]; }
        }
    /* S~ = V^-1 S V^-T via M = V^-1 S (S shared and mostly zero) */
    for (int i = 0; i < NX; i++)
        for (int j = 0; j < NX; j++) {
            double s[LANES] = {0};
            for (int k = 0; k <= i; k++) {
                double sv = w->S[IX(k, j)];
                if (sv != 0.0) FOR_LANES s[l] += Vi[IX(i, k)][l] * sv;
            }
            FOR_LANES M[IX(i, j)][l] = s[l];
        }
    for (int i = 0; i < NX; i++)
        for (int j = 0; j <= i; j++) {
            double s[LANES] = {0};
            for (int k = 0; k <= j; k++) FOR_LANES s[l] += M[IX(i, k)][l] * Vi[IX(j, k)][l];
            FOR_LANES { St[IX(i, j)][l] = s[l]; St[IX(j, i)][l] = s[l]; }
        }
    /* e~0 = V^-1 e0 */
    for (int i = 0; i < NX; i++) {
        double s[LANES] = {0};
        for (int k = 0; k <= i; k++) FOR_LANES s[l] += Vi[IX(i, k)][l] * in->e0[k][l];
        FOR_LANES e[i][l] = s[l];
    }

    memcpy(P, Qt, sizeof P);
    memset(p, 0, sizeof p);
    FOR_LANES c[l] = in->cH[l];
    for (int k = H - 1; k >= 0; k--) {
        double dt[NX][LANES], g[NX][LANES];
        double dPd[LANES] = {0}, dp[LANES] = {0}, trPS[LANES] = {0}, gp[LANES] = {0};
        for (int i = 0; i < NX; i++) { /* d~ = V^-1 d */
            double s[LANES] = {0};
            for (int q = 0; q <= i; q++) FOR_LANES s[l] += Vi[IX(i, q)][l] * in->d[l][k * NX + q];
            FOR_LANES dt[i][l] = s[l];
        }
        for (int i = 0; i < NX; i++) { /* g~ = P~'d~ + p~' */
            double s[LANES] = {0};
            for (int j = 0; j < NX; j++) FOR_LANES s[l] += P[IX(i, j)][l] * dt[j][l];
            FOR_LANES {
                dPd[l] += dt[i][l] * s[l];
                dp[l] += dt[i][l] * p[i][l];
                g[i][l] = s[l] + p[i][l];
            }
        }
        for (int i = 0; i < NX * NX; i++) FOR_LANES trPS[l] += P[i][l] * St[i][l];
        /* Y = (I + P~')^-1 = Li^T Li with I + P~' = Lo Lo^T */
        for (int i = 0; i < NX * NX; i++) FOR_LANES M[i][l] = P[i][l];
        for (int i = 0; i < NX; i++) FOR_LANES M[IX(i, i)][l] += 1.0;
        chol6((const double (*)[LANES])M, Lo, 0.0);
        tri_inv6((const double (*)[LANES])Lo, Li);
        for (int i = 0; i < NX; i++)
            for (int j = 0; j <= i; j++) {
                double s[LANES] = {0};
                for (int q = i; q < NX; q++) FOR_LANES s[l] += Li[IX(q, i)][l] * Li[IX(q, j)][l];
                FOR_LANES { Y[IX(i, j)][l] = s[l]; Y[IX(j, i)][l] = s[l]; }
            }
        for (int i = 0; i < NX; i++) { /* p~ = Y g~ */
            double s[LANES] = {0};
            for (int j = 0; j < NX; j++) FOR_LANES s[l] += Y[IX(i, j)][l] * g[j][l];
            FOR_LANES { y[i][l] = s[l]; gp[l] += g[i][l] * s[l]; }
        }
        FOR_LANES c[l] += dPd[l] + 2.0 * dp[l] + trPS[l] - gp[l];
        if (k == 0) { /* y <- Y P~' e~0 + p~(0), before P~' is overwritten */
            double pe[NX][LANES];
            for (int i = 0; i < NX; i++) {
                double s[LANES] = {0};
                for (int j = 0; j < NX; j++) FOR_LANES s[l] += P[IX(i, j)][l] * e[j][l];
                FOR_LANES pe[i][l] = s[l];
            }
            for (int i = 0; i < NX; i++) {
                double s[LANES];
                FOR_LANES { s[l] = y[i][l]; p[i][l] = y[i][l]; }
                for (int j = 0; j < NX; j++) FOR_LANES s[l] += Y[IX(i, j)][l] * pe[j][l];
                FOR_LANES y[i][l] = s[l];
            }
        } else {
            memcpy(p, y, sizeof p);
        }
        for (int i = 0; i < NX * NX; i++) FOR_LANES P[i][l] = Qt[i][l] - Y[i][l];
        for (int i = 0; i < NX; i++) FOR_LANES P[IX(i, i)][l] += 1.0;
    }

    /* back to the world: v = V^-T y, u0 = -T1^T v, p = V^-T p~, P = V^-T P~ V^-1 */
    double v[NX][LANES], pw[NX][LANES];
    for (int i = 0; i < NX; i++) {
        double s[LANES] = {0}, t[LANES] = {0};
        for (int k = i; k < NX; k++) FOR_LANES { s[l] += Vi[IX(k, i)][l] * y[k][l]; t[l] += Vi[IX(k, i)][l] * p[k][l]; }
        FOR_LANES { v[i][l] = s[l]; pw[i][l] = t[l]; }
    }
    finish_block(nu, (const double (*)[LANES])T1, (const double (*)[LANES])v,
                 (const double (*)[LANES])P, (const double (*)[LANES])p, c,
                 (const double (*)[LANES])e, out);  /* J is invariant: tilde coordinates */
    memcpy(out->p0, pw, sizeof pw);
    if (out->want_P) {
        for (int i = 0; i < NX; i++) /* M = V^-T P~ */
            for (int j = 0; j < NX; j++) {
                double s[LANES] = {0};
                for (int k = i; k < NX; k++) FOR_LANES s[l] += Vi[IX(k, i)][l] * P[IX(k, j)][l];
                FOR_LANES M[IX(i, j)][l] = s[l];
            }
        for (int i = 0; i < NX; i++)
            for (int j = 0; j <= i; j++) {
                double s[LANES] = {0};
                for (int k = j; k < NX; k++) FOR_LANES s[l] += M[IX(i, k)][l] * Vi[IX(k, j)][l];
                FOR_LANES { out->P0[IX(i, j)][l] = s[l]; out->P0[IX(j, i)][l] = s[l]; }
            }
    }
}

static PyObject *dare(PyObject *self, PyObject *args) {
    Py_buffer B, d, e0, cH, Q, Rinv, S, J, u0, P0, p0, c0;
    Py_ssize_t m, group;
    int nu, H;
    if (!PyArg_ParseTuple(args, "niiny*y*y*y*y*y*y*w*w*w*w*w*", &m, &nu, &H, &group, &B, &d, &e0,
                          &cH, &Q, &Rinv, &S, &J, &u0, &P0, &p0, &c0))
        return NULL;
    PyObject *result = NULL;
    if (nu < 1 || nu > MAX_NU || H < 1 || group < 1 || m < 1 || m % group != 0) {
        PyErr_Format(PyExc_ValueError, "bad sizes: nu=%d H=%d group=%zd m=%zd", nu, H, group, m);
        goto done;
    }
    if (!check_len(&B, m * NX * nu, "B") || !check_len(&d, (m / group) * H * NX, "d") ||
        !check_len(&e0, m * NX, "e0") || !check_len(&cH, m, "terminal_cost") ||
        !check_len(&Q, NX * NX, "Q") || !check_len(&Rinv, nu * nu, "Rinv") ||
        !check_len(&S, NX * NX, "S") || !check_len(&J, m, "J") ||
        !check_len(&u0, m * nu, "u0") || !check_len(&P0, m * NX * NX, "P0") ||
        !check_len(&p0, m * NX, "p0") || !check_len(&c0, m, "c0"))
        goto done;
    {
        const double *Bb = B.buf, *db = d.buf, *eb = e0.buf, *cb = cH.buf;
        double *Jb = J.buf, *ub = u0.buf, *Pb = P0.buf, *pb = p0.buf, *c0b = c0.buf;
        Weights w = {nu, H, Q.buf, Rinv.buf, S.buf};
        Py_BEGIN_ALLOW_THREADS
        BlockIn in;
        BlockOut out;
        out.want_P = 1;
        for (Py_ssize_t first = 0; first < m; first += LANES) {
            int count = m - first < LANES ? (int)(m - first) : LANES;
            FOR_LANES {
                Py_ssize_t e = first + (l < count ? l : count - 1); /* pad with the last */
                for (int i = 0; i < NX * nu; i++) in.B[i][l] = Bb[e * NX * nu + i];
                for (int i = 0; i < NX; i++) in.e0[i][l] = eb[e * NX + i];
                in.cH[l] = cb[e];
                in.d[l] = db + (e / group) * H * NX;
            }
            dare_block(&in, &w, &out);
            for (int l = 0; l < count; l++) {
                Py_ssize_t e = first + l;
                Jb[e] = out.J[l];
                c0b[e] = out.c0[l];
                for (int j = 0; j < nu; j++) ub[e * nu + j] = out.u0[j][l];
                for (int i = 0; i < NX; i++) pb[e * NX + i] = out.p0[i][l];
                for (int i = 0; i < NX * NX; i++) Pb[e * NX * NX + i] = out.P0[i][l];
            }
        }
        Py_END_ALLOW_THREADS
        Py_INCREF(Py_None);
        result = Py_None;
    }
done:
    PyBuffer_Release(&B); PyBuffer_Release(&d); PyBuffer_Release(&e0); PyBuffer_Release(&cH);
    PyBuffer_Release(&Q); PyBuffer_Release(&Rinv); PyBuffer_Release(&S); PyBuffer_Release(&J);
    PyBuffer_Release(&u0); PyBuffer_Release(&P0); PyBuffer_Release(&p0); PyBuffer_Release(&c0);
    return result;
}

/* ---------------------------------------------------------------- fused candidate scoring */

/* Wrap to (-pi, pi] exactly as numpy's pi - mod(pi - a, 2 pi) (pose.wrap_angle). */
static double wrap_angle(double a) {
    const double two_pi = 2.0 * M_PI;
    double m = fmod(M_PI - a, two_pi);
    if (m < 0.0) m += two_pi;
    return M_PI - m;
}

/*
 * Score candidate poses of several trials in one pass (Algorithm 1, lines 4-8): FK and B of
 * each candidate, e0 = f(candidate) - r(0) (or of theta0 for every candidate when
 * score_current), c(H) = kappa |candidate - theta0|^2, then the DARE. Candidates of trial g
 * are rows g*group .. g*group+group-1. Candidates at gimbal lock get J = +inf.
 */
static PyObject *evaluate(PyObject *self, PyObject *args) {
    Py_buffer placements, axes, tip, cand, base, theta0, rh, Q, Rinv, S, J, u0, pose, status;
    int nj, H, score_current;
    Py_ssize_t m, group;
    double dt, cos_pitch_min, kappa;
    if (!PyArg_ParseTuple(args, "y*y*y*innny*y*y*y*idddy*y*y*w*w*w*w*", &placements, &axes, &tip,
                          &nj, &m, &group, &H, &cand, &base, &theta0, &rh, &score_current, &dt,
                          &cos_pitch_min, &kappa, &Q, &Rinv, &S, &J, &u0, &pose, &status))
        return NULL;
    PyObject *result = NULL;
    double *scratch = NULL;
    int nu = nj + 1;
    Py_ssize_t trials = group > 0 ? m / group : 0;
    if (nj < 1 || nj > MAX_NJ || H < 1 || group < 1 || m < 1 || m % group != 0) {
        PyErr_Format(PyExc_ValueError, "bad sizes: nj=%d H=%d group=%zd m=%zd", nj, H, group, m);
        goto done;
    }
    if (!check_len(&placements, 12 * nj, "placements") || !check_len(&axes, 3 * nj, "axes") ||
        !check_len(&tip, 12, "tip") || !check_len(&cand, m * nj, "candidates") ||
        !check_len(&base, trials * 2, "base_xy") || !check_len(&theta0, trials * nj, "theta0") ||
        !check_len(&rh, trials * (H + 1) * NX, "r_horizon") || !check_len(&Q, NX * NX, "Q") ||
        !check_len(&Rinv, nu * nu, "Rinv") || !check_len(&S, NX * NX, "S") ||
        !check_len(&J, m, "J") || !check_len(&u0, m * nu, "u0") ||
        !check_len(&pose, m * NX, "pose"))
        goto done;
    if (status.len != m) {
        PyErr_SetString(PyExc_ValueError, "status: expected one byte per candidate");
        goto done;
    }
    /* per trial: reference steps (H x 6) and the current EE pose (6) */
    scratch = PyMem_RawMalloc(sizeof(double) * trials * (H * NX + NX + NX * nu));
    if (!scratch) {
        PyErr_NoMemory();
        goto done;
    }
    {
        const double *pl = placements.buf, *ax = axes.buf, *tp = tip.buf, *cb = cand.buf;
        const double *bb = base.buf, *t0 = theta0.buf, *rb = rh.buf;
        double *Jb = J.buf, *ub = u0.buf, *pob = pose.buf;
        unsigned char *st = status.buf;
        Weights w = {nu, H, Q.buf, Rinv.buf, S.buf};
        double *steps = scratch, *current = scratch + trials * H * NX;
        double *Bscratch = current + trials * NX;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t g = 0; g < trials; g++) {
            const double *r = rb + g * (H + 1) * NX;
            for (int k = 0; k < H; k++)
                for (int i = 0; i < NX; i++) {
                    double v = r[k * NX + i] - r[(k + 1) * NX + i];
                    steps[(g * H + k) * NX + i] = i >= 3 ? wrap_angle(v) : v;
                }
            if (!score_current)
                continue; /* theta0's own EE pose scores nothing: a FK saved per trial */
            chain_one(pl, ax, tp, nj, t0 + g * nj, dt, cos_pitch_min, current + g * NX,
                      Bscratch + g * NX * nu);
            current[g * NX] += bb[2 * g];
            current[g * NX + 1] += bb[2 * g + 1];
        }
        BlockIn in;
        BlockOut out;
        out.want_P = 0;
        double Bone[NX * MAX_NU];
        for (Py_ssize_t first = 0; first < m; first += LANES) {
            int count = m - first < LANES ? (int)(m - first) : LANES;
            for (int l = 0; l < LANES; l++) {
                Py_ssize_t e = first + (l < count ? l : count - 1);
                Py_ssize_t g = e / group;
                const double *th = cb + e * nj, *th0 = t0 + g * nj;
                double *po = pob + e * NX;
                st[e] = (unsigned char)chain_one(pl, ax, tp, nj, th, dt, cos_pitch_min, po, Bone);
                po[0] += bb[2 * g];
                po[1] += bb[2 * g + 1];
                const double *from = score_current ? current + g * NX : po;
                const double *r0 = rb + g * (H + 1) * NX;
                for (int i = 0; i < NX; i++) {
                    double v = from[i] - r0[i];
                    in.e0[i][l] = i >= 3 ? wrap_angle(v) : v;
                }
                double dsq = 0.0;
                for (int i = 0; i < nj; i++) dsq += (th[i] - th0[i]) * (th[i] - th0[i]);
                in.cH[l] = kappa * dsq;
                for (int i = 0; i < NX * nu; i++) in.B[i][l] = Bone[i];
                in.d[l] = steps + g * H * NX;
            }
            dare_block(&in, &w, &out);
            for (int l = 0; l < count; l++) {
                Py_ssize_t e = first + l;
                Jb[e] = st[e] ? INFINITY : out.J[l];
                for (int j = 0; j < nu; j++) ub[e * nu + j] = out.u0[j][l];
            }
        }
        Py_END_ALLOW_THREADS
        Py_INCREF(Py_None);
        result = Py_None;
    }
done:
    PyMem_RawFree(scratch);
    PyBuffer_Release(&placements); PyBuffer_Release(&axes); PyBuffer_Release(&tip);
    PyBuffer_Release(&cand); PyBuffer_Release(&base); PyBuffer_Release(&theta0);
    PyBuffer_Release(&rh); PyBuffer_Release(&Q); PyBuffer_Release(&Rinv); PyBuffer_Release(&S);
    PyBuffer_Release(&J); PyBuffer_Release(&u0); PyBuffer_Release(&pose);
    PyBuffer_Release(&status);
    return result;
}

/* ---------------------------------------------------------------- limits */

/* np.maximum and np.minimum of two numbers: NaN propagates, and a tie (0 and -0) gives the
 * second, so that even the sign of a zero is numpy's. */
static inline double max2(double a, double b) { return (a > b || isnan(a)) ? a : b; }
static inline double min2(double a, double b) { return (a < b || isnan(a)) ? a : b; }

/*
 * The candidate sets of k trials (k x (s + 1) x nq): theta0 first, then theta0 + offsets
 * (k x s x nq) clipped into [lower, upper] as Limits.clip_theta does.
 */
static PyObject *candidate_sets(PyObject *self, PyObject *args) {
    Py_buffer theta0, offsets, lower, upper, out;
    int nq;
    Py_ssize_t k, s;
    if (!PyArg_ParseTuple(args, "inny*y*y*y*w*", &nq, &k, &s, &theta0, &offsets, &lower, &upper,
                          &out))
        return NULL;
    PyObject *result = NULL;
    if (nq < 0 || k < 0 || s < 0) {
        PyErr_Format(PyExc_ValueError, "bad sizes: nq=%d k=%zd s=%zd", nq, k, s);
        goto done;
    }
    if (!check_len(&theta0, k * nq, "theta0") || !check_len(&offsets, k * s * nq, "offsets") ||
        !check_len(&lower, nq, "lower") || !check_len(&upper, nq, "upper") ||
        !check_len(&out, k * (s + 1) * nq, "out"))
        goto done;
    {
        const double *t0 = theta0.buf, *off = offsets.buf, *lo = lower.buf, *hi = upper.buf;
        double *o = out.buf;
        for (Py_ssize_t i = 0; i < k; i++, t0 += nq) {
            for (int q = 0; q < nq; q++) *o++ = t0[q];
            for (Py_ssize_t j = 0; j < s; j++)
                for (int q = 0; q < nq; q++) *o++ = min2(max2(t0[q] + *off++, lo[q]), hi[q]);
        }
        Py_INCREF(Py_None);
        result = Py_None;
    }
done:
    PyBuffer_Release(&theta0); PyBuffer_Release(&offsets); PyBuffer_Release(&lower);
    PyBuffer_Release(&upper); PyBuffer_Release(&out);
    return result;
}

/*
 * Limits.clip_command of one command u (nq + 1) at positions theta (nq), into out: a NaN
 * entry of u is 0, u[0] is clipped to +-u_max[0] and each joint rate to the interval that
 * keeps theta + dt * rate within [lower, upper] (at most its speed limit; a joint outside
 * its limits only moves back). A non-finite theta stops its joint. With a target (nq, or
 * NULL) the joint rates first get the pose change (target - theta) / dt. The operations
 * and their order are Limits.rate_bounds' and the numpy rule this replaced, so the numbers
 * are the same to the bit (tests/test_selection.py holds them to that).
 */
static void clip_one(int nq, const double *u, const double *theta, const double *target,
                     const double *lower, const double *upper, const double *u_max, double dt,
                     double *out) {
    double x = isnan(u[0]) ? 0.0 : u[0];
    out[0] = max2(min2(x, u_max[0]), -u_max[0]);
    for (int j = 0; j < nq; j++) {
        double c = u_max[j + 1], low = 0.0, high = 0.0;
        if (isfinite(theta[j])) { /* lower - theta is never NaN: lower < +inf */
            low = max2(min2((lower[j] - theta[j]) / dt, c), -c);
            high = max2(min2((upper[j] - theta[j]) / dt, c), -c);
        }
        x = target ? u[j + 1] + (target[j] - theta[j]) / dt : u[j + 1];
        out[j + 1] = max2(min2(isnan(x) ? 0.0 : x, high), low);
    }
}

/* Limits.clip_command: m commands u (m x (nq + 1)) at positions theta (m x nq). */
static PyObject *clip_command(PyObject *self, PyObject *args) {
    Py_buffer u, theta, lower, upper, u_max, out;
    int nq;
    Py_ssize_t m;
    double dt;
    if (!PyArg_ParseTuple(args, "iny*y*y*y*y*dw*", &nq, &m, &u, &theta, &lower, &upper, &u_max,
                          &dt, &out))
        return NULL;
    PyObject *result = NULL;
    if (nq < 0 || m < 0) {
        PyErr_Format(PyExc_ValueError, "bad sizes: nq=%d m=%zd", nq, m);
        goto done;
    }
    if (!check_len(&u, m * (nq + 1), "u") || !check_len(&theta, m * nq, "theta") ||
        !check_len(&lower, nq, "lower") || !check_len(&upper, nq, "upper") ||
        !check_len(&u_max, nq + 1, "u_max") || !check_len(&out, m * (nq + 1), "out"))
        goto done;
    {
        const double *ub = u.buf, *tb = theta.buf;
        double *ob = out.buf;
        for (Py_ssize_t i = 0; i < m; i++)
            clip_one(nq, ub + i * (nq + 1), tb + i * nq, NULL, lower.buf, upper.buf, u_max.buf,
                     dt, ob + i * (nq + 1));
        Py_INCREF(Py_None);
        result = Py_None;
    }
done:
    PyBuffer_Release(&u); PyBuffer_Release(&theta); PyBuffer_Release(&lower);
    PyBuffer_Release(&upper); PyBuffer_Release(&u_max); PyBuffer_Release(&out);
    return result;
}

/*
 * Algorithm 1, line 11, for k trials of n candidates once the winners best (k, intp) are
 * known: theta_bar = candidates[i, best[i]] (k x nq), u0_best = u0[i, best[i]] (u0 is
 * k x n x (nq + 1)) or u0[i, 0] (u0 holds the winners' only, k x 1 x (nq + 1)), and the
 * command u = u0_best plus the pose change (theta_bar - theta0) / dt, clipped (clip_one).
 * Returns how many trials' theta0 has a cost (costs[i, 0], costs k x n) that is not finite.
 */
static PyObject *command(PyObject *self, PyObject *args) {
    Py_buffer costs, best, cand, u0, theta0, lower, upper, u_max, tb_out, u0_out, u_out;
    int nq;
    Py_ssize_t k, n, n_u0;
    double dt;
    if (!PyArg_ParseTuple(args, "innny*y*y*y*y*y*y*y*dw*w*w*", &nq, &k, &n, &n_u0, &costs, &best,
                          &cand, &u0, &theta0, &lower, &upper, &u_max, &dt, &tb_out, &u0_out,
                          &u_out))
        return NULL;
    PyObject *result = NULL;
    int nu = nq + 1;
    if (nq < 0 || k < 0 || n < 1 || (n_u0 != n && n_u0 != 1)) {
        PyErr_Format(PyExc_ValueError, "bad sizes: nq=%d k=%zd n=%zd n_u0=%zd", nq, k, n, n_u0);
        goto done;
    }
    if (!check_len(&costs, k * n, "costs") || !check_len(&cand, k * n * nq, "candidates") ||
        !check_len(&u0, k * n_u0 * nu, "u0") || !check_len(&theta0, k * nq, "theta0") ||
        !check_len(&lower, nq, "lower") || !check_len(&upper, nq, "upper") ||
        !check_len(&u_max, nu, "u_max") || !check_len(&tb_out, k * nq, "theta_bar") ||
        !check_len(&u0_out, k * nu, "u0_best") || !check_len(&u_out, k * nu, "u"))
        goto done;
    if (best.len != k * (Py_ssize_t)sizeof(Py_ssize_t)) {
        PyErr_SetString(PyExc_ValueError, "best: expected one intp per trial");
        goto done;
    }
    {
        const double *cb = costs.buf, *c = cand.buf, *ub = u0.buf, *t0 = theta0.buf;
        const Py_ssize_t *bb = best.buf;
        double *tb = tb_out.buf, *u0b = u0_out.buf, *uo = u_out.buf;
        Py_ssize_t refused = 0;
        for (Py_ssize_t i = 0; i < k; i++) {
            Py_ssize_t b = bb[i];
            if (b < 0 || b >= n) {
                PyErr_Format(PyExc_IndexError, "best[%zd] = %zd: not a candidate", i, b);
                goto done;
            }
            refused += !isfinite(cb[i * n]);
            memcpy(tb + i * nq, c + (i * n + b) * nq, sizeof(double) * nq);
            memcpy(u0b + i * nu, ub + (i * n_u0 + (n_u0 == 1 ? 0 : b)) * nu, sizeof(double) * nu);
            clip_one(nq, u0b + i * nu, t0 + i * nq, tb + i * nq, lower.buf, upper.buf, u_max.buf,
                     dt, uo + i * nu);
        }
        result = PyLong_FromSsize_t(refused);
    }
done:
    PyBuffer_Release(&costs); PyBuffer_Release(&best); PyBuffer_Release(&cand);
    PyBuffer_Release(&u0); PyBuffer_Release(&theta0); PyBuffer_Release(&lower);
    PyBuffer_Release(&upper); PyBuffer_Release(&u_max); PyBuffer_Release(&tb_out);
    PyBuffer_Release(&u0_out); PyBuffer_Release(&u_out);
    return result;
}

static PyMethodDef methods[] = {
    {"candidate_sets", candidate_sets, METH_VARARGS,
     "candidate_sets(nq, k, s, theta0, offsets, lower, upper, out)"},
    {"clip_command", clip_command, METH_VARARGS,
     "clip_command(nq, m, u, theta, lower, upper, u_max, dt, out)"},
    {"command", command, METH_VARARGS,
     "command(nq, k, n, n_u0, costs, best, candidates, u0, theta0, lower, upper, u_max, dt, "
     "theta_bar_out, u0_best_out, u_out) -> trials whose theta0 cost is not finite"},
    {"chain_fk", chain_fk, METH_VARARGS,
     "chain_fk(placements, axes, tip, nj, m, theta, dt, cos_pitch_min, pose_out, B_out, "
     "status_out) -> number of configurations at gimbal lock"},
    {"dare", dare, METH_VARARGS,
     "dare(m, nu, H, group, B, d, e0, terminal_cost, Q, Rinv, S, J_out, u0_out, P0_out, "
     "p0_out, c0_out)"},
    {"evaluate", evaluate, METH_VARARGS,
     "evaluate(placements, axes, tip, nj, m, group, H, candidates, base_xy, theta0, r_horizon, "
     "score_current, dt, cos_pitch_min, kappa, Q, Rinv, S, J_out, u0_out, pose_out, "
     "status_out)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "_kernels",
    .m_doc = "Batched kinematics, DARE and candidate scoring (see kinematics.py, dare.py, "
             "planning.py).",
    .m_size = -1,
    .m_methods = methods,
};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&module); }
