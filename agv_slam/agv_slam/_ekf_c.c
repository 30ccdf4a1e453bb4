/* Compiled per-scan kernels of the EKF: the numpy code of agv_slam.observation_model,
 * agv_slam.association and agv_slam.ekf that runs once per landmark or per (detection,
 * landmark) pair, as one C loop each instead of ~10-30 numpy calls on short arrays.
 *
 * range_bearing, mahalanobis, visible, valid_detections and predict_rows repeat the numpy
 * code operation for operation (the same products, sums and divisions in the same order;
 * numpy's remainder (npy_divmod) and minimum NaN rules; libm's sin, cos, atan2, asin as
 * numpy's float64 loops call them), so both give identical floats. innovation_cov sums the
 * 2x5 by 5x5 products in its own order where numpy calls BLAS (dgemm, fused multiply-adds):
 * its S differs from numpy's in the last bits; S only feeds the association's d^2 table,
 * never the state. Built without floating-point contraction (setup.py: -ffp-contract=off)
 * or fast-math.
 *
 * agv_slam.kernels picks the implementation; the callers validate the inputs (float64
 * C-contiguous arrays, intp indices in range). Design notes: docs/design.md (## Estimation).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define NPY_NO_DEPRECATED_API NPY_2_0_API_VERSION
#include <numpy/arrayobject.h>

#include <math.h>

/* observation_model.MIN_RANGE_M: the Jacobians of a nearer landmark are those at it [m]. */
#define MIN_RANGE_M 1e-3

/* numpy's elementwise rules ------------------------------------------------------------ */
static inline double np_min(double a, double b) { return (a <= b || a != a) ? a : b; }
static inline double np_max(double a, double b) { return (a >= b || a != a) ? a : b; }

/* np.remainder of float64 (npy_divmod's modulus). */
static inline double np_remainder(double a, double b)
{
    double mod = fmod(a, b);
    if (!b) return mod;
    if (mod) {
        if ((b < 0) != (mod < 0)) mod += b;
    } else {
        mod = copysign(0.0, b);
    }
    return mod;
}

/* geometry.wrap_angles: atan2(sin a, cos a), -pi mapped to pi. */
static inline double wrap(double a)
{
    double w = atan2(sin(a), cos(a));
    return w == -M_PI ? M_PI : w;
}

/* The bearing wrap of mahalanobis_table and pair_system: remainder(b + pi, 2 pi) - pi. */
static inline double wrap_rem(double b) { return np_remainder(b + M_PI, 2.0 * M_PI) - M_PI; }

static PyArrayObject *new_array(int nd, npy_intp *dims, int type)
{
    return (PyArrayObject *)PyArray_SimpleNew(nd, dims, type);
}

static int check(PyArrayObject *a, int nd, const char *what)
{
    if (PyArray_TYPE(a) != NPY_DOUBLE || PyArray_NDIM(a) != nd || !PyArray_IS_C_CONTIGUOUS(a)) {
        PyErr_Format(PyExc_TypeError, "%s: a C-contiguous float64 array of %d dimensions", what,
                     nd);
        return -1;
    }
    return 0;
}

/* range_bearing(landmarks (k, 2), sx, sy, dsx, dsy, yaw) -> (zhat, HR, HL, below):
 * observation_model.predict_range_bearing after laser_in_map; below: some range under
 * MIN_RANGE_M (or NaN-free check left to the caller: NaN is not below). */
static PyObject *range_bearing(PyObject *self, PyObject *args)
{
    PyArrayObject *lm;
    double sx, sy, dsx, dsy, yaw;
    if (!PyArg_ParseTuple(args, "O!ddddd", &PyArray_Type, &lm, &sx, &sy, &dsx, &dsy, &yaw))
        return NULL;
    if (check(lm, 2, "landmarks") || PyArray_DIM(lm, 1) != 2) {
        if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "landmarks: (k, 2)");
        return NULL;
    }
    npy_intp k = PyArray_DIM(lm, 0);
    npy_intp dz[2] = {k, 2}, dr[3] = {k, 2, 3}, dl[3] = {k, 2, 2};
    PyArrayObject *zhat = new_array(2, dz, NPY_DOUBLE);
    PyArrayObject *HR = new_array(3, dr, NPY_DOUBLE);
    PyArrayObject *HL = new_array(3, dl, NPY_DOUBLE);
    if (!zhat || !HR || !HL) {
        Py_XDECREF(zhat); Py_XDECREF(HR); Py_XDECREF(HL);
        return NULL;
    }
    const double *L = (const double *)PyArray_DATA(lm);
    double *z = (double *)PyArray_DATA(zhat), *hr = (double *)PyArray_DATA(HR),
           *hl = (double *)PyArray_DATA(HL);
    const double min2 = MIN_RANGE_M * MIN_RANGE_M;
    int below = 0;
    for (npy_intp j = 0; j < k; j++) {
        double dx = L[2 * j] - sx, dy = L[2 * j + 1] - sy;
        double q = dx * dx + dy * dy;
        double rng = sqrt(q);
        z[2 * j] = rng;
        z[2 * j + 1] = wrap(atan2(dy, dx) - yaw);
        if (rng < MIN_RANGE_M) below = 1;
        if (q < min2) { /* np.maximum(q, MIN^2) (NaN stays NaN: not below) */
            q = np_max(q, min2);
            rng = sqrt(q);
        }
        double h00 = dx / rng, h01 = dy / rng, h10 = -dy / q, h11 = dx / q;
        double *l = hl + 4 * j, *r = hr + 6 * j;
        l[0] = h00; l[1] = h01; l[2] = h10; l[3] = h11;
        r[0] = -h00; r[1] = -h01; r[2] = -(h00 * dsx + h01 * dsy);
        r[3] = -h10; r[4] = -h11; r[5] = -(h10 * dsx + h11 * dsy) - 1.0;
    }
    return Py_BuildValue("NNNO", zhat, HR, HL, below ? Py_True : Py_False);
}

/* innovation_cov(P (size, size), idx (k,) intp, o, HR (k, 2, 3), HL (k, 2, 2), r_var, b_var)
 * -> S (k, 2, 2): EkfSlam.innovation_covariances, H_j P_jj H_j^T + R on the columns robot
 * X, Y, theta and landmark idx[j] (o + 2 idx[j], + 1); the off-diagonal the mean of both. */
static PyObject *innovation_cov(PyObject *self, PyObject *args)
{
    PyArrayObject *P, *idx, *HR, *HL;
    Py_ssize_t o;
    double rv, bv;
    if (!PyArg_ParseTuple(args, "O!O!nO!O!dd", &PyArray_Type, &P, &PyArray_Type, &idx, &o,
                          &PyArray_Type, &HR, &PyArray_Type, &HL, &rv, &bv))
        return NULL;
    if (check(P, 2, "P") || check(HR, 3, "HR") || check(HL, 3, "HL")) return NULL;
    if (PyArray_TYPE(idx) != NPY_INTP || PyArray_NDIM(idx) != 1 || !PyArray_IS_C_CONTIGUOUS(idx)) {
        PyErr_SetString(PyExc_TypeError, "idx: a C-contiguous intp array");
        return NULL;
    }
    npy_intp k = PyArray_DIM(idx, 0), size = PyArray_DIM(P, 1);
    if (PyArray_DIM(HR, 0) != k || PyArray_DIM(HL, 0) != k) {
        PyErr_SetString(PyExc_ValueError, "HR, HL: one block per index");
        return NULL;
    }
    const npy_intp *ix = (const npy_intp *)PyArray_DATA(idx);
    for (npy_intp j = 0; j < k; j++) {
        if (ix[j] < 0 || o + 2 * ix[j] + 1 >= size || o + 2 * ix[j] + 1 >= PyArray_DIM(P, 0)) {
            PyErr_SetString(PyExc_IndexError, "landmark index outside P");
            return NULL;
        }
    }
    npy_intp ds[3] = {k, 2, 2};
    PyArrayObject *S = new_array(3, ds, NPY_DOUBLE);
    if (!S) return NULL;
    const double *p = (const double *)PyArray_DATA(P);
    const double *hr = (const double *)PyArray_DATA(HR), *hl = (const double *)PyArray_DATA(HL);
    double *s = (double *)PyArray_DATA(S);
    for (npy_intp j = 0; j < k; j++) {
        npy_intp c[5] = {0, 1, 2, o + 2 * ix[j], o + 2 * ix[j] + 1};
        const double *r = hr + 6 * j, *l = hl + 4 * j;
        double H[2][5] = {{r[0], r[1], r[2], l[0], l[1]}, {r[3], r[4], r[5], l[2], l[3]}};
        double T[2][5];
        for (int a = 0; a < 2; a++)
            for (int b = 0; b < 5; b++) {
                double acc = 0.0;
                for (int e = 0; e < 5; e++) acc += H[a][e] * p[c[e] * size + c[b]];
                T[a][b] = acc;
            }
        double out[2][2];
        for (int a = 0; a < 2; a++)
            for (int b = 0; b < 2; b++) {
                double acc = 0.0;
                for (int e = 0; e < 5; e++) acc += T[a][e] * H[b][e];
                out[a][b] = acc;
            }
        double s01 = 0.5 * (out[0][1] + out[1][0]);
        s[4 * j] = out[0][0] + rv;
        s[4 * j + 1] = s01;
        s[4 * j + 2] = s01;
        s[4 * j + 3] = out[1][1] + bv;
    }
    return (PyObject *)S;
}

/* mahalanobis(z (m, 2), zhat (n, 2), S (n, 2, 2)) -> d2 (m, n): association.mahalanobis_table. */
static PyObject *mahalanobis(PyObject *self, PyObject *args)
{
    PyArrayObject *Z, *Zh, *S;
    if (!PyArg_ParseTuple(args, "O!O!O!", &PyArray_Type, &Z, &PyArray_Type, &Zh, &PyArray_Type,
                          &S))
        return NULL;
    if (check(Z, 2, "z") || check(Zh, 2, "zhat") || check(S, 3, "S")) return NULL;
    npy_intp m = PyArray_DIM(Z, 0), n = PyArray_DIM(Zh, 0);
    if (PyArray_DIM(S, 0) != n || PyArray_DIM(Z, 1) != 2 || PyArray_DIM(Zh, 1) != 2) {
        PyErr_SetString(PyExc_ValueError, "z (m, 2), zhat (n, 2), S (n, 2, 2)");
        return NULL;
    }
    npy_intp dd[2] = {m, n};
    PyArrayObject *D = new_array(2, dd, NPY_DOUBLE);
    if (!D) return NULL;
    const double *z = (const double *)PyArray_DATA(Z), *zh = (const double *)PyArray_DATA(Zh),
                 *s = (const double *)PyArray_DATA(S);
    double *d2 = (double *)PyArray_DATA(D);
    for (npy_intp i = 0; i < m; i++)
        for (npy_intp j = 0; j < n; j++) {
            const double *sj = s + 4 * j;
            double a = sj[0], b = sj[1], c = sj[2], d = sj[3];
            double det = a * d - b * c;
            double n0 = z[2 * i] - zh[2 * j];
            double n1 = wrap_rem(z[2 * i + 1] - zh[2 * j + 1]);
            d2[i * n + j] = (d * n0 * n0 - (b + c) * n0 * n1 + a * n1 * n1) / det;
        }
    return (PyObject *)D;
}

/* visible(zhat (n, 2), max_range, half_fov, occlusion_radius, min_range) -> bool (n,):
 * association.predicted_visible. */
static PyObject *visible(PyObject *self, PyObject *args)
{
    PyArrayObject *Zh;
    double max_r, half_fov, rho, min_r;
    if (!PyArg_ParseTuple(args, "O!dddd", &PyArray_Type, &Zh, &max_r, &half_fov, &rho, &min_r))
        return NULL;
    if (check(Zh, 2, "zhat")) return NULL;
    npy_intp n = PyArray_DIM(Zh, 0);
    npy_intp dv[1] = {n};
    PyArrayObject *V = new_array(1, dv, NPY_BOOL);
    if (!V) return NULL;
    const double *zh = (const double *)PyArray_DATA(Zh);
    npy_bool *vis = (npy_bool *)PyArray_DATA(V);
    npy_intp *cand = PyMem_Malloc((size_t)(n ? n : 1) * sizeof(npy_intp));
    double *half = PyMem_Malloc((size_t)(n ? n : 1) * sizeof(double));
    char *hidden = PyMem_Malloc((size_t)(n ? n : 1));
    if (!cand || !half || !hidden) {
        PyMem_Free(cand); PyMem_Free(half); PyMem_Free(hidden); Py_DECREF(V);
        return PyErr_NoMemory();
    }
    npy_intp nc = 0;
    for (npy_intp j = 0; j < n; j++) {
        vis[j] = zh[2 * j] <= max_r && fabs(zh[2 * j + 1]) <= half_fov;
        if (vis[j]) cand[nc++] = j;
    }
    if (nc > 1 && rho > 0.0) {
        for (npy_intp t = 0; t < nc; t++) half[t] = asin(np_min(1.0, rho / zh[2 * cand[t]]));
        /* hides[i, j] = r_i < r_j and db_ij < half_i + half_j: j hidden if any i hides it */
        for (npy_intp tj = 0; tj < nc; tj++) {
            double rj = zh[2 * cand[tj]], bj = zh[2 * cand[tj] + 1];
            char h = 0;
            for (npy_intp ti = 0; ti < nc && !h; ti++) {
                double ri = zh[2 * cand[ti]], bi = zh[2 * cand[ti] + 1];
                double db = fabs(np_remainder(bi - bj + M_PI, 2.0 * M_PI) - M_PI);
                h = ri < rj && db < half[ti] + half[tj];
            }
            hidden[tj] = h;
        }
        for (npy_intp t = 0; t < nc; t++)
            if (hidden[t]) vis[cand[t]] = 0;
    }
    if (min_r > 0.0)
        for (npy_intp j = 0; j < n; j++) vis[j] = vis[j] && zh[2 * j] >= min_r;
    PyMem_Free(cand);
    PyMem_Free(half);
    PyMem_Free(hidden);
    return (PyObject *)V;
}

/* valid_detections(z (m, 2)) -> (out (k, 2), refused): observation_model.valid_detections. */
static PyObject *valid_detections(PyObject *self, PyObject *args)
{
    PyArrayObject *Z;
    if (!PyArg_ParseTuple(args, "O!", &PyArray_Type, &Z)) return NULL;
    if (check(Z, 2, "z")) return NULL;
    npy_intp m = PyArray_DIM(Z, 0), k = 0;
    const double *z = (const double *)PyArray_DATA(Z);
    for (npy_intp i = 0; i < m; i++)
        if (isfinite(z[2 * i]) && isfinite(z[2 * i + 1]) && z[2 * i] >= MIN_RANGE_M) k++;
    npy_intp dims[2] = {k, 2};
    PyArrayObject *O = new_array(2, dims, NPY_DOUBLE);
    if (!O) return NULL;
    double *out = (double *)PyArray_DATA(O);
    npy_intp t = 0;
    for (npy_intp i = 0; i < m; i++)
        if (isfinite(z[2 * i]) && isfinite(z[2 * i + 1]) && z[2 * i] >= MIN_RANGE_M) {
            out[2 * t] = z[2 * i];
            out[2 * t + 1] = wrap(z[2 * i + 1]);
            t++;
        }
    return Py_BuildValue("Nn", O, (Py_ssize_t)(m - k));
}

/* predict_rows(P (size, size), d, a02, a12): EkfSlam.predict's P_RL <- A_x P_RL, rows X
 * and Y gain a02, a12 times row theta (columns 3..d), mirrored into columns X and Y. */
static PyObject *predict_rows(PyObject *self, PyObject *args)
{
    PyArrayObject *P;
    Py_ssize_t d;
    double a02, a12;
    if (!PyArg_ParseTuple(args, "O!ndd", &PyArray_Type, &P, &d, &a02, &a12)) return NULL;
    if (check(P, 2, "P")) return NULL;
    npy_intp size = PyArray_DIM(P, 1);
    if (d > size || d > PyArray_DIM(P, 0) || d < 3) {
        PyErr_SetString(PyExc_ValueError, "d outside P");
        return NULL;
    }
    double *p = (double *)PyArray_DATA(P);
    double *r0 = p, *r1 = p + size, *r2 = p + 2 * size;
    for (npy_intp c = 3; c < d; c++) {
        double t = r2[c];
        r0[c] += a02 * t;
        r1[c] += a12 * t;
        p[c * size] = r0[c];
        p[c * size + 1] = r1[c];
    }
    Py_RETURN_NONE;
}


/* pair_model(pairs (M, 2) intp, HR (n, 2, 3), HL (n, 2, 2), z (m, 2), zhat (n, 2), o)
 * -> (cols, H, nu): EkfSlam.pair_system's stacked Jacobian on the columns robot X, Y,
 * theta then each distinct landmark's two (in the pairs' order if all are distinct, else
 * sorted, as np.unique), and nu = z[det] - zhat[lm] with the bearings wrapped to [-pi, pi). */
static PyObject *pair_model(PyObject *self, PyObject *args)
{
    PyArrayObject *Pr, *HR, *HL, *Z, *Zh;
    Py_ssize_t o;
    if (!PyArg_ParseTuple(args, "O!O!O!O!O!n", &PyArray_Type, &Pr, &PyArray_Type, &HR,
                          &PyArray_Type, &HL, &PyArray_Type, &Z, &PyArray_Type, &Zh, &o))
        return NULL;
    if (check(HR, 3, "HR") || check(HL, 3, "HL") || check(Z, 2, "z") || check(Zh, 2, "zhat"))
        return NULL;
    if (PyArray_TYPE(Pr) != NPY_INTP || PyArray_NDIM(Pr) != 2 || PyArray_DIM(Pr, 1) != 2
        || !PyArray_IS_C_CONTIGUOUS(Pr)) {
        PyErr_SetString(PyExc_TypeError, "pairs: a C-contiguous (M, 2) intp array");
        return NULL;
    }
    npy_intp M = PyArray_DIM(Pr, 0), n = PyArray_DIM(Zh, 0), m = PyArray_DIM(Z, 0);
    const npy_intp *pr = (const npy_intp *)PyArray_DATA(Pr);
    for (npy_intp p = 0; p < M; p++)
        if (pr[2 * p] < 0 || pr[2 * p] >= m || pr[2 * p + 1] < 0 || pr[2 * p + 1] >= n
            || PyArray_DIM(HR, 0) != n || PyArray_DIM(HL, 0) != n) {
            PyErr_SetString(PyExc_IndexError, "pair outside the detections or landmarks");
            return NULL;
        }
    npy_intp *uniq = PyMem_Malloc((size_t)(M ? M : 1) * sizeof(npy_intp));
    npy_intp *t = PyMem_Malloc((size_t)(M ? M : 1) * sizeof(npy_intp));
    if (!uniq || !t) {
        PyMem_Free(uniq); PyMem_Free(t);
        return PyErr_NoMemory();
    }
    int distinct = 1;
    for (npy_intp p = 0; p < M && distinct; p++)
        for (npy_intp q = 0; q < p; q++)
            if (pr[2 * p + 1] == pr[2 * q + 1]) { distinct = 0; break; }
    npy_intp nu_ = 0;
    if (distinct) {
        for (npy_intp p = 0; p < M; p++) { uniq[p] = pr[2 * p + 1]; t[p] = p; }
        nu_ = M;
    } else { /* sorted distinct landmarks, each pair's position among them */
        for (npy_intp p = 0; p < M; p++) {
            npy_intp v = pr[2 * p + 1], k = 0;
            while (k < nu_ && uniq[k] < v) k++;
            if (k < nu_ && uniq[k] == v) continue;
            for (npy_intp r = nu_; r > k; r--) uniq[r] = uniq[r - 1];
            uniq[k] = v;
            nu_++;
        }
        for (npy_intp p = 0; p < M; p++) {
            npy_intp k = 0;
            while (uniq[k] != pr[2 * p + 1]) k++;
            t[p] = k;
        }
    }
    npy_intp nc = 3 + 2 * nu_;
    npy_intp dc[1] = {nc}, dh[2] = {2 * M, nc}, dn[1] = {2 * M};
    PyArrayObject *C = new_array(1, dc, NPY_INTP);
    PyArrayObject *H = (PyArrayObject *)PyArray_ZEROS(2, dh, NPY_DOUBLE, 0);
    PyArrayObject *N = new_array(1, dn, NPY_DOUBLE);
    if (!C || !H || !N) {
        Py_XDECREF(C); Py_XDECREF(H); Py_XDECREF(N);
        PyMem_Free(uniq); PyMem_Free(t);
        return NULL;
    }
    npy_intp *cols = (npy_intp *)PyArray_DATA(C);
    double *h = (double *)PyArray_DATA(H), *nu = (double *)PyArray_DATA(N);
    const double *hr = (const double *)PyArray_DATA(HR), *hl = (const double *)PyArray_DATA(HL);
    const double *z = (const double *)PyArray_DATA(Z), *zh = (const double *)PyArray_DATA(Zh);
    cols[0] = 0; cols[1] = 1; cols[2] = 2;
    for (npy_intp k = 0; k < nu_; k++) {
        cols[3 + 2 * k] = o + 2 * uniq[k];
        cols[4 + 2 * k] = o + 2 * uniq[k] + 1;
    }
    for (npy_intp p = 0; p < M; p++) {
        npy_intp i = pr[2 * p], j = pr[2 * p + 1];
        for (int r = 0; r < 2; r++) {
            double *row = h + (2 * p + r) * nc;
            row[0] = hr[6 * j + 3 * r];
            row[1] = hr[6 * j + 3 * r + 1];
            row[2] = hr[6 * j + 3 * r + 2];
            row[3 + 2 * t[p]] = hl[4 * j + 2 * r];
            row[4 + 2 * t[p]] = hl[4 * j + 2 * r + 1];
        }
        nu[2 * p] = z[2 * i] - zh[2 * j];
        nu[2 * p + 1] = wrap_rem(z[2 * i + 1] - zh[2 * j + 1]);
    }
    PyMem_Free(uniq);
    PyMem_Free(t);
    return Py_BuildValue("NNN", C, H, N);
}

/* symmetrize_r(S (q, q), r_var, b_var): in place, S <- 0.5 (S + S^T) with r_var, b_var
 * added to the even and odd diagonal entries (EkfSlam.pair_system's R). */
static PyObject *symmetrize_r(PyObject *self, PyObject *args)
{
    PyArrayObject *S;
    double rv, bv;
    if (!PyArg_ParseTuple(args, "O!dd", &PyArray_Type, &S, &rv, &bv)) return NULL;
    if (check(S, 2, "S") || PyArray_DIM(S, 0) != PyArray_DIM(S, 1)) {
        if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "S: square");
        return NULL;
    }
    npy_intp q = PyArray_DIM(S, 0);
    double *s = (double *)PyArray_DATA(S);
    for (npy_intp i = 0; i < q; i++) {
        s[i * q + i] = 0.5 * (s[i * q + i] + s[i * q + i]) + ((i % 2) ? bv : rv);
        for (npy_intp j = i + 1; j < q; j++) {
            double v = 0.5 * (s[i * q + j] + s[j * q + i]);
            s[i * q + j] = v;
            s[j * q + i] = v;
        }
    }
    Py_RETURN_NONE;
}

/* compatible(d2 (m, n), gate) -> pairs (M, 2) intp: association.compatible_pairs, the
 * (detection, landmark) pairs with d2 below the gate by detection, then d2 (ties: by
 * landmark, np.lexsort being stable). */
static PyObject *compatible(PyObject *self, PyObject *args)
{
    PyArrayObject *D;
    double gate;
    if (!PyArg_ParseTuple(args, "O!d", &PyArray_Type, &D, &gate)) return NULL;
    if (check(D, 2, "d2")) return NULL;
    npy_intp m = PyArray_DIM(D, 0), n = PyArray_DIM(D, 1), M = 0;
    const double *d2 = (const double *)PyArray_DATA(D);
    for (npy_intp k = 0; k < m * n; k++) M += d2[k] < gate;
    npy_intp dp[2] = {M, 2};
    PyArrayObject *Pr = new_array(2, dp, NPY_INTP);
    if (!Pr) return NULL;
    npy_intp *pr = (npy_intp *)PyArray_DATA(Pr), p = 0;
    for (npy_intp i = 0; i < m; i++) {
        npy_intp first = p;
        const double *row = d2 + i * n;
        for (npy_intp j = 0; j < n; j++) {
            if (!(row[j] < gate)) continue;
            npy_intp k = p; /* stable insertion by d2 among this detection's pairs */
            while (k > first && row[pr[2 * (k - 1) + 1]] > row[j]) {
                pr[2 * k] = pr[2 * (k - 1)];
                pr[2 * k + 1] = pr[2 * (k - 1) + 1];
                k--;
            }
            pr[2 * k] = i;
            pr[2 * k + 1] = j;
            p++;
        }
    }
    return (PyObject *)Pr;
}

static inline double np_clip(double x, double lo, double hi) { return np_min(np_max(x, lo), hi); }

/* evidence_look(log_odds, last_look_s, idx (k,) intp increasing, ranges (k,), hit (k,) bool,
 * stamp_s, edges, hit_ev, miss_ev, look_interval_s, bound, clutter_log_odds or None,
 * hit_c, miss_c) -> True, or False (idx not strictly increasing: nothing done, the caller
 * runs the numpy code, whose fancy assignment has other rules for repeated indices):
 * landmark_evidence.EvidenceModel.look. */
static PyObject *evidence_look(PyObject *self, PyObject *args)
{
    PyArrayObject *LO, *LL, *IX, *R, *HIT, *E, *HE, *ME, *HC, *MC;
    PyObject *clutter;
    double stamp, interval, bound;
    if (!PyArg_ParseTuple(args, "O!O!O!O!O!dO!O!O!ddOO!O!", &PyArray_Type, &LO, &PyArray_Type,
                          &LL, &PyArray_Type, &IX, &PyArray_Type, &R, &PyArray_Type, &HIT,
                          &stamp, &PyArray_Type, &E, &PyArray_Type, &HE, &PyArray_Type, &ME,
                          &interval, &bound, &clutter, &PyArray_Type, &HC, &PyArray_Type, &MC))
        return NULL;
    PyArrayObject *LC = NULL;
    if (clutter != Py_None) {
        if (!PyArray_Check(clutter)) {
            PyErr_SetString(PyExc_TypeError, "clutter_log_odds: an array or None");
            return NULL;
        }
        LC = (PyArrayObject *)clutter;
        if (check(LC, 1, "clutter_log_odds")) return NULL;
    }
    if (check(LO, 1, "log_odds") || check(LL, 1, "last_look_s") || check(R, 1, "ranges")
        || check(E, 1, "edges") || check(HE, 1, "hit") || check(ME, 1, "miss")
        || check(HC, 1, "hit_c") || check(MC, 1, "miss_c"))
        return NULL;
    if (PyArray_TYPE(IX) != NPY_INTP || PyArray_NDIM(IX) != 1 || !PyArray_IS_C_CONTIGUOUS(IX)
        || PyArray_TYPE(HIT) != NPY_BOOL || PyArray_NDIM(HIT) != 1
        || !PyArray_IS_C_CONTIGUOUS(HIT)) {
        PyErr_SetString(PyExc_TypeError, "idx: intp, matched: bool (C-contiguous)");
        return NULL;
    }
    npy_intp k = PyArray_DIM(IX, 0), n = PyArray_DIM(LO, 0), ne = PyArray_DIM(E, 0);
    npy_intp nb = PyArray_DIM(HE, 0);
    if (PyArray_DIM(R, 0) != k || PyArray_DIM(HIT, 0) != k || PyArray_DIM(LL, 0) != n
        || (LC && PyArray_DIM(LC, 0) != n) || ne < 2 || nb < 1 || PyArray_DIM(ME, 0) != nb
        || PyArray_DIM(HC, 0) != nb || PyArray_DIM(MC, 0) != nb) {
        PyErr_SetString(PyExc_ValueError, "evidence_look: inconsistent sizes");
        return NULL;
    }
    const npy_intp *ix = (const npy_intp *)PyArray_DATA(IX);
    for (npy_intp t = 0; t < k; t++)
        if (ix[t] < 0 || ix[t] >= n || (t && ix[t] <= ix[t - 1])) Py_RETURN_FALSE;
    double *lo = (double *)PyArray_DATA(LO), *ll = (double *)PyArray_DATA(LL);
    double *lc = LC ? (double *)PyArray_DATA(LC) : NULL;
    const double *r = (const double *)PyArray_DATA(R), *e = (const double *)PyArray_DATA(E);
    const double *he = (const double *)PyArray_DATA(HE), *me = (const double *)PyArray_DATA(ME);
    const double *hc = (const double *)PyArray_DATA(HC), *mc = (const double *)PyArray_DATA(MC);
    const npy_bool *hit = (const npy_bool *)PyArray_DATA(HIT);
    for (npy_intp t = 0; t < k; t++) {
        double rt = r[t];
        /* a match just outside the profile is a detection all the same; a miss there no look */
        if (!((rt >= e[0] && rt <= e[ne - 1]) || (hit[t] && isfinite(rt)))) continue;
        npy_intp b = 0; /* searchsorted(edges, r, side="right") - 1, clipped to the bins */
        while (b < ne && e[b] <= rt) b++;
        b -= 1;
        if (b < 0) b = 0;
        if (b > nb - 1) b = nb - 1;
        npy_intp j = ix[t];
        double delta = hit[t] ? he[b] : me[b], w = 1.0;
        int weighted = interval > 0.0;
        if (weighted) {
            double dt = stamp - ll[j];
            w = isfinite(dt) ? np_clip(dt / interval, 0.0, 1.0) : 1.0;
            delta *= w;
        }
        lo[j] = np_clip(lo[j] + delta, -bound, bound);
        if (lc) {
            double dc = hit[t] ? hc[b] : mc[b];
            if (weighted) dc *= w;
            lc[j] = np_clip(lc[j] + dc, -bound, bound);
        }
        ll[j] = stamp;
    }
    Py_RETURN_TRUE;
}

/* min_dist2(points (k, 2), x, y) -> the least (p_x - x)^2 + (p_y - y)^2 (inf: no points;
 * NaN if one is NaN, as np.min): CompressedEkf.needs_switch's nearest landmark of B. */
static PyObject *min_dist2(PyObject *self, PyObject *args)
{
    PyArrayObject *Pt;
    double x, y;
    if (!PyArg_ParseTuple(args, "O!dd", &PyArray_Type, &Pt, &x, &y)) return NULL;
    if (check(Pt, 2, "points") || PyArray_DIM(Pt, 1) != 2) {
        if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "points: (k, 2)");
        return NULL;
    }
    npy_intp k = PyArray_DIM(Pt, 0);
    const double *p = (const double *)PyArray_DATA(Pt);
    double best = INFINITY;
    for (npy_intp j = 0; j < k; j++) {
        double dx = p[2 * j] - x, dy = p[2 * j + 1] - y;
        best = np_min(best, dx * dx + dy * dy);
        if (best != best) break;
    }
    return PyFloat_FromDouble(best);
}

static PyMethodDef methods[] = {
    {"range_bearing", range_bearing, METH_VARARGS, "predict_range_bearing's loop"},
    {"innovation_cov", innovation_cov, METH_VARARGS, "innovation_covariances' loop"},
    {"mahalanobis", mahalanobis, METH_VARARGS, "mahalanobis_table's loop"},
    {"visible", visible, METH_VARARGS, "predicted_visible's loop"},
    {"valid_detections", valid_detections, METH_VARARGS, "valid_detections' loop"},
    {"predict_rows", predict_rows, METH_VARARGS, "EkfSlam.predict's P_RL update"},
    {"pair_model", pair_model, METH_VARARGS, "pair_system's H, nu and columns"},
    {"symmetrize_r", symmetrize_r, METH_VARARGS, "pair_system's S symmetrized, plus R"},
    {"compatible", compatible, METH_VARARGS, "compatible_pairs' selection"},
    {"evidence_look", evidence_look, METH_VARARGS, "EvidenceModel.look's loop"},
    {"min_dist2", min_dist2, METH_VARARGS, "needs_switch's nearest point"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_ekf_c",
                                    "Compiled per-scan kernels of the EKF", -1, methods};

PyMODINIT_FUNC PyInit__ekf_c(void)
{
    import_array();
    return PyModule_Create(&module);
}
