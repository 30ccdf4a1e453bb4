/* Compiled hot path of the pole detector: agv_slam.detector's numpy code, operation for
 * operation, so both give identical floats (the same products, sums and divisions in the
 * same order; numpy's NaN rules for minimum/maximum/clip; np.add.reduceat's summation
 * order, reduceat_sum; libm's sin, cos, asin, hypot as numpy's float64 loops call them).
 * Built without floating-point contraction (setup.py: -ffp-contract=off) or fast-math.
 *
 * agv_slam.detector validates the inputs (float64 C-contiguous arrays, Python floats and
 * ints), picks the implementation and builds its Rods from the arrays returned here.
 * Design notes: docs/design.md (_detector_c.c).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define NPY_NO_DEPRECATED_API NPY_2_0_API_VERSION
#include <numpy/arrayobject.h>

#include <math.h>
#include <stdlib.h>
#include <string.h>

/* Fewest beams on an object for a circle fit (detector.MIN_FIT_BEAMS). */
#define MIN_FIT_BEAMS 3
/* Gauss-Newton iterations of the geometric circle fit (detector._FIT_ITERATIONS). */
#define FIT_ITERATIONS 2
/* numpy's pairwise-summation block (PW_BLOCKSIZE, numpy/_core/src/umath/loops_utils.h.src). */
#define PW_BLOCK 128

/* --- numpy's elementwise rules ------------------------------------------------------ */
static inline double np_min(double a, double b) { return (a <= b || a != a) ? a : b; }
static inline double np_max(double a, double b) { return (a >= b || a != a) ? a : b; }
static inline double np_clip(double x, double lo, double hi) { return np_min(np_max(x, lo), hi); }

/* numpy's pairwise sum of a[0:n] (DOUBLE_pairwise_sum): under 8 values a plain loop from
 * -0.0; up to 128 eight accumulators combined as ((r0+r1)+(r2+r3))+((r4+r5)+(r6+r7)), then
 * the rest one by one; above that the two halves (the first a multiple of 8) apart. */
static double pairwise(const double *a, npy_intp n)
{
    if (n < 8) {
        double res = -0.0;
        for (npy_intp i = 0; i < n; i++) res += a[i];
        return res;
    }
    if (n <= PW_BLOCK) {
        double r[8];
        npy_intp i;
        for (i = 0; i < 8; i++) r[i] = a[i];
        for (i = 8; i < n - (n % 8); i += 8)
            for (int k = 0; k < 8; k++) r[k] += a[i + k];
        double res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for (; i < n; i++) res += a[i];
        return res;
    }
    npy_intp n2 = n / 2;
    n2 -= n2 % 8;
    return pairwise(a, n2) + pairwise(a + n2, n - n2);
}

/* np.add.reduceat's sum of a[start:stop] (stop > start): the first value plus the pairwise
 * sum of the others (the ufunc's reduce loop over the rest). */
static inline double reduceat_sum(const double *a, npy_intp start, npy_intp stop)
{
    return a[start] + pairwise(a + start + 1, stop - start - 1);
}

/* --- shared steps ------------------------------------------------------------------- */
/* Hit and far masks of detector._prepare (a lone far beam between hits: unknown). */
static void classify(const double *r, npy_intp n, double lo, double far_above, char *hit,
                     char *far)
{
    for (npy_intp i = 0; i < n; i++) {
        far[i] = r[i] > far_above; /* +inf included, NaN excluded */
        hit[i] = r[i] >= lo && !far[i];
    }
    for (npy_intp i = 1; i + 1 < n; i++) /* hit is final: clearing far in place is the mask */
        if (far[i] && hit[i - 1] && hit[i + 1]) far[i] = 0;
}

/* detector.diameter_bounds of one object. */
static inline void bounds(double r_mean, double extent_min, double extent_max, double *lo,
                          double *hi)
{
    *lo = 2.0 * r_mean * sin(0.5 * np_min(extent_min, M_PI));
    double s_hi = sin(0.5 * np_min(extent_max, M_PI));
    *hi = s_hi < 1.0 ? 2.0 * r_mean * s_hi / np_max(1.0 - s_hi, 1e-12) : INFINITY;
}

/* detector._rod_centres of one rod. */
static inline void centre(double r_mean, npy_intp n_beams, double bearing, double spacing,
                          double radius, double *out)
{
    double depth = 0.25 * M_PI * radius;
    if (n_beams == 1) {
        double m = np_clip(r_mean * spacing - radius, 1e-9, radius);
        depth = (m * sqrt(np_max(radius * radius - m * m, 0.0))
                 + radius * radius * asin(m / radius)) / (2.0 * m);
    }
    double rc = r_mean + depth;
    out[0] = rc * cos(bearing);
    out[1] = rc * sin(bearing);
}

/* np.searchsorted(a[0:n], v, side): the first index whose value is >= v (left) or > v
 * (right), a ascending. */
static npy_intp search(const npy_intp *a, npy_intp n, npy_intp v, int right)
{
    npy_intp lo = 0, hi = n;
    while (lo < hi) {
        npy_intp mid = lo + (hi - lo) / 2;
        if (right ? a[mid] <= v : a[mid] < v)
            lo = mid + 1;
        else
            hi = mid;
    }
    return lo;
}

/* --- arrays in and out -------------------------------------------------------------- */
/* A 1-D float64 (or intp) C-contiguous array, else TypeError. */
static int vector_of(PyObject *o, int type, const char *name)
{
    if (!PyArray_Check(o) || PyArray_NDIM((PyArrayObject *)o) != 1
        || PyArray_TYPE((PyArrayObject *)o) != type
        || !PyArray_IS_C_CONTIGUOUS((PyArrayObject *)o)) {
        PyErr_Format(PyExc_TypeError, "%s: a 1-D C-contiguous %s array is required", name,
                     type == NPY_DOUBLE ? "float64" : "intp");
        return 0;
    }
    return 1;
}

static PyObject *new_array(int nd, npy_intp *dims, int type, const void *src, size_t bytes)
{
    PyObject *a = PyArray_SimpleNew(nd, dims, type);
    if (a != NULL && bytes > 0) memcpy(PyArray_DATA((PyArrayObject *)a), src, bytes);
    return a;
}

/* The tuple (points (k, 2), D_min, D_max, beams, mean range, middle extent, first, last)
 * of k rods followed by two more arrays; NULL (error set) if any allocation failed. */
static PyObject *rods_tuple(npy_intp k, const double *points, const double *d_lo,
                            const double *d_hi, const npy_intp *count, const double *r_mean,
                            const double *middle, const npy_intp *first, const npy_intp *last,
                            PyObject *extra0, PyObject *extra1)
{
    npy_intp dims2[2] = {k, 2}, dims1[1] = {k};
    PyObject *items[10] = {
        new_array(2, dims2, NPY_DOUBLE, points, sizeof(double) * 2 * k),
        new_array(1, dims1, NPY_DOUBLE, d_lo, sizeof(double) * k),
        new_array(1, dims1, NPY_DOUBLE, d_hi, sizeof(double) * k),
        new_array(1, dims1, NPY_INTP, count, sizeof(npy_intp) * k),
        new_array(1, dims1, NPY_DOUBLE, r_mean, sizeof(double) * k),
        new_array(1, dims1, NPY_DOUBLE, middle, sizeof(double) * k),
        new_array(1, dims1, NPY_INTP, first, sizeof(npy_intp) * k),
        new_array(1, dims1, NPY_INTP, last, sizeof(npy_intp) * k),
        extra0, extra1,
    };
    PyObject *t = PyTuple_New(10);
    int failed = t == NULL;
    for (int i = 0; i < 10; i++) {
        if (items[i] == NULL) failed = 1;
    }
    if (failed) {
        for (int i = 0; i < 10; i++) Py_XDECREF(items[i]);
        Py_XDECREF(t);
        if (!PyErr_Occurred()) PyErr_NoMemory();
        return NULL;
    }
    for (int i = 0; i < 10; i++) PyTuple_SET_ITEM(t, i, items[i]);
    return t;
}

/* --- spike -------------------------------------------------------------------------- */
static const char spike_doc[] =
    "spike(r, lo, far_above, far_range, report_max, one_side, both_sides, merge_gap,\n"
    "      max_skipped, angle_min, inc, rod_d_hi, rod_d_lo, radius)\n\n"
    "detector.spike_rods on float64 ranges r with the limits of detector._prepare\n"
    "(rod_d_hi/rod_d_lo: rod_diameter_m +/- diameter_tolerance_m). Returns (points (k, 2),\n"
    "D_min, D_max, beams, mean range, middle extent, first and last beam of each rod, the\n"
    "ranges rr, the hit mask); k = 0 for no rods.";

static PyObject *spike(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *ro;
    double lo, far_above, far_range, report_max, one_side, both_sides, merge_gap;
    double angle_min, inc, rod_d_hi, rod_d_lo, radius;
    Py_ssize_t max_skipped;
    if (!PyArg_ParseTuple(args, "Odddddddnddddd", &ro, &lo, &far_above, &far_range,
                          &report_max, &one_side, &both_sides, &merge_gap, &max_skipped,
                          &angle_min, &inc, &rod_d_hi, &rod_d_lo, &radius)
        || !vector_of(ro, NPY_DOUBLE, "r"))
        return NULL;
    const double *r = PyArray_DATA((PyArrayObject *)ro);
    npy_intp n = PyArray_SIZE((PyArrayObject *)ro);
    npy_intp dims[1] = {n};
    PyObject *rr_o = PyArray_SimpleNew(1, dims, NPY_DOUBLE);
    PyObject *hit_o = PyArray_SimpleNew(1, dims, NPY_BOOL);
    double *dwork = malloc(sizeof(double) * (9 * (size_t)n + 2));
    npy_intp *iwork = malloc(sizeof(npy_intp) * (9 * (size_t)n + 2));
    char *cwork = malloc(4 * (size_t)n + 1);
    PyObject *result = NULL;
    if (rr_o == NULL || hit_o == NULL || dwork == NULL || iwork == NULL || cwork == NULL) {
        if (!PyErr_Occurred()) PyErr_NoMemory();
        goto done;
    }
    double *rr = PyArray_DATA((PyArrayObject *)rr_o);
    char *hit = PyArray_DATA((PyArrayObject *)hit_o);
    char *far = cwork, *spk = cwork + n, *link = cwork + 2 * n, *has = cwork + 3 * n;
    double *r_mean = dwork, *hsum = dwork + n, *csum = dwork + 2 * n + 1, *points = dwork + 3 * n + 1;
    double *d_lo = dwork + 5 * n + 1, *d_hi = dwork + 6 * n + 1, *middle = dwork + 7 * n + 1;
    npy_intp *a = iwork, *b = iwork + n, *count = iwork + 2 * n, *prev = iwork + 3 * n, *nxt = iwork + 4 * n;
    npy_intp *last_known = iwork + 5 * n, *hcount = iwork + 6 * n, *kidx = iwork + 7 * n + 1;
    npy_intp k = 0, m = 0;

    classify(r, n, lo, far_above, hit, far);
    int any_hit = 0, all_known = 1;
    for (npy_intp i = 0; i < n; i++) {
        if (hit[i]) {
            rr[i] = np_min(r[i], far_range);
            any_hit = 1;
        } else if (far[i]) {
            rr[i] = far_range;
        } else {
            rr[i] = NAN;
            all_known = 0;
        }
    }
    if (n < 2 || !any_hit) goto emit;
    memset(spk, 0, n);
    for (npy_intp i = 0; i + 1 < n; i++) {
        double st = rr[i + 1] - rr[i];
        if (st > one_side) spk[i] = 1;
        if (st < -one_side) spk[i + 1] = 1;
    }
    for (npy_intp i = 1; i + 1 < n; i++)
        if ((rr[i + 1] - rr[i]) - (rr[i] - rr[i - 1]) > both_sides) spk[i] = 1;
    int any_spike = 0;
    for (npy_intp i = 0; i < n; i++) {
        spk[i] = spk[i] && hit[i] && r[i] <= report_max;
        any_spike |= spk[i];
    }
    if (!any_spike) goto emit;
    /* links between beams i and i+1 (unknown beams take the last known range, bridging at
     * most max_skipped of them) */
    if (all_known) {
        for (npy_intp i = 0; i + 1 < n; i++)
            link[i] = fabs(rr[i + 1] - rr[i]) <= merge_gap && hit[i + 1] && hit[i];
    } else {
        npy_intp lk = 0;
        for (npy_intp i = 0; i < n; i++) {
            if ((hit[i] || far[i]) && i > lk) lk = i;
            last_known[i] = lk;
        }
        for (npy_intp i = 0; i + 1 < n; i++) {
            npy_intp k0 = last_known[i], k1 = last_known[i + 1];
            int linkable0 = hit[k0] && i - k0 <= max_skipped;
            int linkable1 = hit[k1] && i + 1 - k1 <= max_skipped;
            link[i] = fabs(rr[k1] - rr[k0]) <= merge_gap && linkable1 && linkable0;
        }
    }
    /* the runs of linked beams holding a spike: first beam a, last beam b */
    {
        npy_intp start = 0;
        int spiked = 0;
        for (npy_intp i = 0; i < n; i++) {
            spiked |= spk[i];
            if (i == n - 1 || !link[i]) {
                if (spiked) {
                    a[k] = start;
                    b[k] = i;
                    k++;
                }
                start = i + 1;
                spiked = 0;
            }
        }
    }
    if (!all_known) {
        /* a run ends at its last hit, not on the unknown beams it bridged (last_known is
         * reused for the last hit) */
        npy_intp lh = 0;
        for (npy_intp i = 0; i < n; i++) {
            if (hit[i] && i > lh) lh = i;
            last_known[i] = lh;
        }
        for (npy_intp j = 0; j < k; j++) b[j] = last_known[b[j]];
        /* prefix sums as np.cumsum (one after the other) of the hits' ranges and counts */
        hsum[0] = 0.0;
        hcount[0] = 0;
        npy_intp nk = 0;
        for (npy_intp i = 0; i < n; i++) {
            hsum[i + 1] = hsum[i] + (hit[i] ? rr[i] : 0.0);
            hcount[i + 1] = hcount[i] + (hit[i] ? 1 : 0);
            if (hit[i] || far[i]) kidx[nk++] = i;
        }
        for (npy_intp j = 0; j < k; j++) {
            count[j] = hcount[b[j] + 1] - hcount[a[j]];
            r_mean[j] = (hsum[b[j] + 1] - hsum[a[j]]) / (double)count[j];
            /* the known beams before a and after b (np.searchsorted on their indices) */
            npy_intp before = search(kidx, nk, a[j], 0) - 1, after = search(kidx, nk, b[j], 1);
            has[j] = before >= 0 && after < nk;
            prev[j] = kidx[before > 0 ? before : 0];
            nxt[j] = kidx[after < nk - 1 ? after : nk - 1];
        }
    } else {
        if (b[k - 1] + 1 < n) { /* detector._segment_means: reduceat */
            for (npy_intp j = 0; j < k; j++)
                r_mean[j] = reduceat_sum(rr, a[j], b[j] + 1) / (double)(b[j] - a[j] + 1);
        } else { /* the last run ends the array: differences of the cumulative sum */
            double acc = 0.0;
            for (npy_intp i = 0; i < n; i++) {
                acc = i == 0 ? rr[0] : acc + rr[i];
                csum[i] = acc;
            }
            for (npy_intp j = 0; j < k; j++)
                r_mean[j] = (csum[b[j]] - csum[a[j]] + rr[a[j]]) / (double)(b[j] - a[j] + 1);
        }
        for (npy_intp j = 0; j < k; j++) {
            count[j] = b[j] - a[j] + 1;
            has[j] = a[j] > 0 && b[j] < n - 1;
            prev[j] = a[j] - 1 > 0 ? a[j] - 1 : 0;
            nxt[j] = b[j] + 1 < n - 1 ? b[j] + 1 : n - 1;
        }
    }
    for (npy_intp j = 0; j < k; j++) {
        int passed = has[j] && rr[prev[j]] > rr[a[j]] && rr[nxt[j]] > rr[b[j]];
        double extent_lo = (double)(b[j] - a[j]) * inc;
        double extent_hi = (double)(nxt[j] - prev[j]) * inc;
        double lo_j, hi_j;
        bounds(r_mean[j], extent_lo, extent_hi, &lo_j, &hi_j);
        if (!(lo_j <= rod_d_hi && hi_j >= rod_d_lo && passed && r_mean[j] <= report_max))
            continue;
        double bearing = angle_min + (0.5 * inc) * (double)(a[j] + b[j]);
        centre(r_mean[j], count[j], bearing, inc, radius, points + 2 * m);
        d_lo[m] = lo_j;
        d_hi[m] = hi_j;
        middle[m] = 0.5 * (extent_lo + extent_hi);
        count[m] = count[j];
        r_mean[m] = r_mean[j];
        a[m] = a[j];
        b[m] = b[j];
        m++;
    }
emit:
    result = rods_tuple(m, points, d_lo, d_hi, count, r_mean, middle, a, b, rr_o, hit_o);
    rr_o = hit_o = NULL; /* the tuple owns them (or released them) */
done:
    Py_XDECREF(rr_o);
    Py_XDECREF(hit_o);
    free(dwork);
    free(iwork);
    free(cwork);
    return result;
}

/* --- cluster ------------------------------------------------------------------------ */
static const char cluster_doc[] =
    "cluster(r, lo, far_above, far_range, report_max, ratio, gap_m, max_skipped, line_tol,\n"
    "        angle_min, inc, rod_d_hi, rod_d_lo, radius)\n\n"
    "detector.cluster_rods on float64 ranges r with the limits of detector._prepare\n"
    "(ratio: detector.breakpoint_ratio). Returns (points (k, 2), D_min, D_max, beams, mean\n"
    "range, middle extent, first and last padded index of each rod, the padded ranges rp\n"
    "and beam indices kp); k = 0 for no rods.";

/* detector._on_line of padded beam j; unit_steps: every edge tested has both neighbours
 * one beam away (the numpy code then takes the equal-spacing formula for all of them). */
static inline int on_line(const double *rp, const char *hp, const npy_intp *kp, double inc,
                          double tol, npy_intp j, int unit_steps)
{
    double r0 = rp[j - 1], r1 = rp[j], r2 = rp[j + 1], inv_line;
    if (unit_steps) {
        inv_line = (1.0 / r0 + 1.0 / r2) * (0.5 / cos(inc));
    } else {
        npy_intp dl = kp[j] - kp[j - 1], dr = kp[j + 1] - kp[j];
        inv_line = (sin((double)dr * inc) / r0 + sin((double)dl * inc) / r2)
                   / sin((double)(dl + dr) * inc);
    }
    double resid = fabs(inv_line - 1.0 / r1) * (r1 * r1);
    return resid <= tol && hp[j - 1] && hp[j] && hp[j + 1];
}

static PyObject *cluster(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *ro;
    double lo, far_above, far_range, report_max, ratio, gap_m, line_tol;
    double angle_min, inc, rod_d_hi, rod_d_lo, radius;
    Py_ssize_t max_skipped;
    if (!PyArg_ParseTuple(args, "Oddddddndddddd", &ro, &lo, &far_above, &far_range,
                          &report_max, &ratio, &gap_m, &max_skipped, &line_tol, &angle_min,
                          &inc, &rod_d_hi, &rod_d_lo, &radius)
        || !vector_of(ro, NPY_DOUBLE, "r"))
        return NULL;
    const double *r = PyArray_DATA((PyArrayObject *)ro);
    npy_intp n = PyArray_SIZE((PyArrayObject *)ro);
    /* hit, far */
    char *cwork = malloc(4 * (size_t)n + 8);
    PyObject *result = NULL, *rp_o = NULL, *kp_o = NULL;
    double *dwork = NULL;
    npy_intp *iwork = NULL;
    if (cwork == NULL) return PyErr_NoMemory();
    char *hit = cwork, *far = cwork + n;
    classify(r, n, lo, far_above, hit, far);
    npy_intp m = 0, k = 0, w = 0;
    int any_hit = 0;
    for (npy_intp i = 0; i < n; i++) {
        m += hit[i] || far[i];
        any_hit |= hit[i];
    }
    npy_intp dims[1] = {m + 2};
    rp_o = PyArray_SimpleNew(1, dims, NPY_DOUBLE);
    kp_o = PyArray_SimpleNew(1, dims, NPY_INTP);
    dwork = malloc(sizeof(double) * (8 * (size_t)m + 8));
    iwork = malloc(sizeof(npy_intp) * (6 * (size_t)m + 8));
    if (rp_o == NULL || kp_o == NULL || dwork == NULL || iwork == NULL) {
        if (!PyErr_Occurred()) PyErr_NoMemory();
        goto done;
    }
    double *rp = PyArray_DATA((PyArrayObject *)rp_o);
    npy_intp *kp = PyArray_DATA((PyArrayObject *)kp_o);
    char *hp = cwork + 2 * n, *cut = cwork + 3 * n + 2; /* m + 2 and m + 1 (m <= n) */
    double *step = dwork, *gap = dwork + m + 1, *points = dwork + 2 * m + 2, *d_lo = dwork + 4 * m + 2;
    double *d_hi = dwork + 5 * m + 2, *r_mean = dwork + 6 * m + 2, *middle = dwork + 7 * m + 2;
    npy_intp *s = iwork, *e = iwork + m, *count = iwork + 2 * m, *jj = iwork + 3 * m; /* jj: 2m */
    char *wall = far; /* far is no longer needed once the padded arrays are built */
    if (m < 3 || !any_hit) goto emit;
    /* padded arrays of the known beams: index 1..m, pads at 0 and m+1 */
    hp[0] = hp[m + 1] = 0;
    for (npy_intp i = 0, q = 1; i < n; i++) {
        if (hit[i] || far[i]) {
            kp[q] = i;
            rp[q] = np_min(r[i], far_range);
            hp[q] = hit[i];
            q++;
        }
    }
    kp[0] = kp[1] - 1;
    kp[m + 1] = kp[m] + 1;
    rp[0] = rp[m + 1] = -1.0;
    /* 1. segmentation: pair j joins padded beams j and j+1 */
    for (npy_intp j = 0; j <= m; j++) {
        step[j] = rp[j + 1] - rp[j];
        gap[j] = np_min(rp[j + 1], rp[j]) * ratio + gap_m;
    }
    gap[0] = gap[m] = INFINITY;
    for (npy_intp j = 0; j <= m; j++) {
        cut[j] = fabs(step[j]) > gap[j] || !hp[j + 1] || !hp[j];
        if (m < n && kp[j + 1] - kp[j] > max_skipped + 1) cut[j] = 1;
    }
    npy_intp ns = 0, ne = 0;
    for (npy_intp q = 1; q <= m; q++) {
        if (hp[q] && cut[q - 1]) s[ns++] = q;
        if (hp[q] && cut[q]) e[ne++] = q;
    }
    /* 2. in front of both neighbours by more than the gap */
    for (npy_intp t = 0; t < ns; t++) {
        npy_intp st = s[t], en = e[t];
        int ok = step[st - 1] < -gap[st - 1] && step[en] > gap[en];
        if (m < n)
            ok = ok && kp[st] - kp[st - 1] <= max_skipped + 1
                 && kp[en + 1] - kp[en] <= max_skipped + 1;
        if (ok) {
            s[k] = st;
            e[k] = en;
            k++;
        }
    }
    if (k == 0) goto emit;
    /* 4. wall ends: one formula for all 2k edges, as the numpy code decides it */
    memset(wall, 0, k);
    if (line_tol > 0.0) {
        int unit = 1;
        for (npy_intp t = 0; t < k; t++) {
            jj[t] = e[t] + 1;
            jj[k + t] = s[t] - 1;
        }
        for (npy_intp t = 0; t < 2 * k; t++)
            unit = unit && kp[jj[t]] - kp[jj[t] - 1] == 1 && kp[jj[t] + 1] - kp[jj[t]] == 1;
        for (npy_intp t = 0; t < k; t++)
            wall[t] = on_line(rp, hp, kp, inc, line_tol, jj[t], unit)
                      | on_line(rp, hp, kp, inc, line_tol, jj[k + t], unit);
    }
    /* 3. diameter bounds; 5. centres */
    for (npy_intp t = 0; t < k; t++) {
        npy_intp st = s[t], en = e[t];
        npy_intp ks = kp[st], ke = kp[en], outer = kp[en + 1] - kp[st - 1];
        double rm = reduceat_sum(rp, st, en + 1) / (double)(en - st + 1);
        double lo_t, hi_t;
        bounds(rm, (double)(ke - ks) * inc, (double)outer * inc, &lo_t, &hi_t);
        if (!(lo_t <= rod_d_hi && hi_t >= rod_d_lo && rm <= report_max) || wall[t]) continue;
        npy_intp c = en - st + 1;
        centre(rm, c, angle_min + (0.5 * inc) * (double)(ks + ke), (0.5 * inc) * (double)outer,
               radius, points + 2 * w);
        d_lo[w] = lo_t;
        d_hi[w] = hi_t;
        count[w] = c;
        r_mean[w] = rm;
        middle[w] = (0.5 * inc) * (double)(ke - ks + outer);
        s[w] = st;
        e[w] = en;
        w++;
    }
emit:
    result = rods_tuple(w, points, d_lo, d_hi, count, r_mean, middle, s, e, rp_o, kp_o);
    rp_o = kp_o = NULL; /* the tuple owns them (or released them) */
done:
    Py_XDECREF(rp_o);
    Py_XDECREF(kp_o);
    free(cwork);
    free(dwork);
    free(iwork);
    return result;
}

/* --- diameters ---------------------------------------------------------------------- */
/* detector.fit_circles of g groups (every counts[j] >= 1) into centre (g, 2), rho,
 * var_factor, valid; work: 10 * max(counts) doubles. */
static void fit(const double *x, const double *y, const npy_intp *counts, npy_intp g,
                double *cen, double *rho, double *var_factor, char *valid, double *work,
                npy_intp size)
{
    double *u = work, *v = work + size, *col[8];
    for (int c = 0; c < 8; c++) col[c] = work + (2 + c) * size;
    npy_intp p0 = 0;
    for (npy_intp j = 0; j < g; j++) {
        npy_intp c = counts[j];
        double n = (double)c;
        double xm = reduceat_sum(x, p0, p0 + c) / n, ym = reduceat_sum(y, p0, p0 + c) / n;
        for (npy_intp i = 0; i < c; i++) {
            u[i] = x[p0 + i] - xm;
            v[i] = y[p0 + i] - ym;
            double z = u[i] * u[i] + v[i] * v[i];
            col[0][i] = u[i] * u[i];
            col[1][i] = v[i] * v[i];
            col[2][i] = u[i] * v[i];
            col[3][i] = u[i] * z;
            col[4][i] = v[i] * z;
        }
        double suu = reduceat_sum(col[0], 0, c), svv = reduceat_sum(col[1], 0, c);
        double suv = reduceat_sum(col[2], 0, c), suz = reduceat_sum(col[3], 0, c);
        double svz = reduceat_sum(col[4], 0, c);
        double det = suu * svv - suv * suv, scale = (suu + svv) * (suu + svv);
        int ok = c >= MIN_FIT_BEAMS && scale > 0.0 && det > 1e-9 * scale;
        if (!ok) det = 1.0;
        double a = 0.5 * (svv * suz - suv * svz) / det;
        double b = 0.5 * (suu * svz - suv * suz) / det;
        double s_d = 0.0, s_uu = 0.0, s_vv = 0.0, s_uv = 0.0, det_gn = 0.0;
        for (int it = 0; it <= FIT_ITERATIONS; it++) {
            for (npy_intp i = 0; i < c; i++) {
                double du = u[i] - a, dv = v[i] - b;
                double d = np_max(hypot(du, dv), 1e-12);
                double cu = du / d, cv = dv / d; /* -dd/da, -dd/db */
                col[0][i] = d;
                col[1][i] = cu;
                col[2][i] = cv;
                col[3][i] = cu * cu;
                col[4][i] = cv * cv;
                col[5][i] = cu * cv;
                col[6][i] = cu * d;
                col[7][i] = cv * d;
            }
            s_d = reduceat_sum(col[0], 0, c);
            double s_u = reduceat_sum(col[1], 0, c), s_v = reduceat_sum(col[2], 0, c);
            s_uu = reduceat_sum(col[3], 0, c);
            s_vv = reduceat_sum(col[4], 0, c);
            s_uv = reduceat_sum(col[5], 0, c);
            double s_ud = reduceat_sum(col[6], 0, c), s_vd = reduceat_sum(col[7], 0, c);
            double m11 = s_uu - s_u * s_u / n, m22 = s_vv - s_v * s_v / n;
            double m12 = s_uv - s_u * s_v / n;
            det_gn = m11 * m22 - m12 * m12;
            if (it == FIT_ITERATIONS) break;
            double g1 = s_ud - s_u * s_d / n, g2 = s_vd - s_v * s_d / n;
            m11 = m11 * (1.0 + 1e-3); /* Levenberg-Marquardt damping */
            m22 = m22 * (1.0 + 1e-3);
            double det_damped = m11 * m22 - m12 * m12;
            int good = ok && det_damped > 0.0;
            if (!good) det_damped = 1.0;
            a = a + (good ? (m22 * g1 - m12 * g2) / det_damped : 0.0);
            b = b + (good ? (m11 * g2 - m12 * g1) / det_damped : 0.0);
        }
        double rho_j = s_d / n;
        ok = ok && det_gn > 1e-18;
        double vf = (s_uu * s_vv - s_uv * s_uv) / (n * (ok ? det_gn : 1.0));
        double cx = a + xm, cy = b + ym;
        ok = ok && isfinite(cx) && isfinite(cy) && isfinite(rho_j) && isfinite(vf);
        ok = ok && rho_j < 1e3 * sqrt((suu + svv) / n);
        cen[2 * j] = cx;
        cen[2 * j + 1] = cy;
        rho[j] = rho_j;
        var_factor[j] = vf;
        valid[j] = (char)ok;
        p0 += c;
    }
}

static npy_intp max_count(const npy_intp *counts, npy_intp g)
{
    npy_intp size = 0;
    for (npy_intp j = 0; j < g; j++)
        if (counts[j] > size) size = counts[j];
    return size;
}

static const char fit_circles_doc[] =
    "fit_circles(x, y, counts)\n\n"
    "detector.fit_circles (float64 x, y; intp counts): centres (g, 2), radii,\n"
    "var(rho)/sigma^2, validity; None if a count is below 1.";

static PyObject *fit_circles(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *xo, *yo, *co;
    if (!PyArg_ParseTuple(args, "OOO", &xo, &yo, &co) || !vector_of(xo, NPY_DOUBLE, "x")
        || !vector_of(yo, NPY_DOUBLE, "y") || !vector_of(co, NPY_INTP, "counts"))
        return NULL;
    const npy_intp *counts = PyArray_DATA((PyArrayObject *)co);
    npy_intp g = PyArray_SIZE((PyArrayObject *)co), total = 0;
    for (npy_intp j = 0; j < g; j++) {
        if (counts[j] < 1) {
            Py_RETURN_NONE; /* not a case of the compiled code: the caller runs numpy's */
        }
        total += counts[j];
    }
    if (total > PyArray_SIZE((PyArrayObject *)xo) || total > PyArray_SIZE((PyArrayObject *)yo)) {
        PyErr_SetString(PyExc_ValueError, "counts: more points than x, y hold");
        return NULL;
    }
    npy_intp size = max_count(counts, g);
    npy_intp d2[2] = {g, 2}, d1[1] = {g};
    PyObject *cen = PyArray_SimpleNew(2, d2, NPY_DOUBLE);
    PyObject *rho = PyArray_SimpleNew(1, d1, NPY_DOUBLE);
    PyObject *vf = PyArray_SimpleNew(1, d1, NPY_DOUBLE);
    PyObject *ok = PyArray_SimpleNew(1, d1, NPY_BOOL);
    double *work = malloc(sizeof(double) * (10 * (size_t)size + 1));
    if (cen == NULL || rho == NULL || vf == NULL || ok == NULL || work == NULL) {
        Py_XDECREF(cen);
        Py_XDECREF(rho);
        Py_XDECREF(vf);
        Py_XDECREF(ok);
        free(work);
        return PyErr_Occurred() ? NULL : PyErr_NoMemory();
    }
    fit(PyArray_DATA((PyArrayObject *)xo), PyArray_DATA((PyArrayObject *)yo), counts, g,
        PyArray_DATA((PyArrayObject *)cen), PyArray_DATA((PyArrayObject *)rho),
        PyArray_DATA((PyArrayObject *)vf), PyArray_DATA((PyArrayObject *)ok), work, size);
    free(work);
    return Py_BuildValue("(NNNN)", cen, rho, vf, ok);
}

static const char rod_diameters_doc[] =
    "rod_diameters(x, y, counts, r_mean, d_lo, d_hi, middle_extent, fit_var_scale)\n\n"
    "detector.rod_diameters; fit_var_scale = 4*range_sigma_m**2 (computed by the caller as\n"
    "the numpy code does). Returns (estimates, standard deviations); None if a count is\n"
    "below 1.";

static PyObject *rod_diameters(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *xo, *yo, *co, *rmo, *lo_o, *hi_o, *mo;
    double fit_var_scale;
    if (!PyArg_ParseTuple(args, "OOOOOOOd", &xo, &yo, &co, &rmo, &lo_o, &hi_o, &mo,
                          &fit_var_scale)
        || !vector_of(xo, NPY_DOUBLE, "x") || !vector_of(yo, NPY_DOUBLE, "y")
        || !vector_of(co, NPY_INTP, "counts") || !vector_of(rmo, NPY_DOUBLE, "r_mean")
        || !vector_of(lo_o, NPY_DOUBLE, "d_lo") || !vector_of(hi_o, NPY_DOUBLE, "d_hi")
        || !vector_of(mo, NPY_DOUBLE, "middle_extent"))
        return NULL;
    npy_intp k = PyArray_SIZE((PyArrayObject *)co);
    const npy_intp *counts = PyArray_DATA((PyArrayObject *)co);
    const double *x = PyArray_DATA((PyArrayObject *)xo), *y = PyArray_DATA((PyArrayObject *)yo);
    const double *r_mean = PyArray_DATA((PyArrayObject *)rmo);
    const double *d_lo = PyArray_DATA((PyArrayObject *)lo_o);
    const double *d_hi = PyArray_DATA((PyArrayObject *)hi_o);
    const double *middle = PyArray_DATA((PyArrayObject *)mo);
    npy_intp total = 0, nfit = 0, npts = 0;
    for (npy_intp j = 0; j < k; j++) {
        if (counts[j] < 1) {
            Py_RETURN_NONE; /* not a case of the compiled code: the caller runs numpy's */
        }
        total += counts[j];
        if (counts[j] >= MIN_FIT_BEAMS) {
            nfit++;
            npts += counts[j];
        }
    }
    if (total > PyArray_SIZE((PyArrayObject *)xo) || total > PyArray_SIZE((PyArrayObject *)yo)
        || PyArray_SIZE((PyArrayObject *)rmo) < k || PyArray_SIZE((PyArrayObject *)lo_o) < k
        || PyArray_SIZE((PyArrayObject *)hi_o) < k || PyArray_SIZE((PyArrayObject *)mo) < k) {
        PyErr_SetString(PyExc_ValueError, "rod_diameters: array sizes do not match counts");
        return NULL;
    }
    npy_intp d1[1] = {k};
    PyObject *est_o = PyArray_SimpleNew(1, d1, NPY_DOUBLE);
    PyObject *sig_o = PyArray_SimpleNew(1, d1, NPY_DOUBLE);
    npy_intp size = max_count(counts, k);
    double *dwork = malloc(sizeof(double) * (2 * (size_t)npts + 5 * (size_t)nfit
                                         + 10 * (size_t)size + 1));
    npy_intp *cf = calloc((size_t)nfit + 1, sizeof(npy_intp));
    char *ok = malloc((size_t)nfit + 1);
    if (est_o == NULL || sig_o == NULL || dwork == NULL || cf == NULL || ok == NULL) {
        Py_XDECREF(est_o);
        Py_XDECREF(sig_o);
        free(dwork);
        free(cf);
        free(ok);
        return PyErr_Occurred() ? NULL : PyErr_NoMemory();
    }
    double *est = PyArray_DATA((PyArrayObject *)est_o);
    double *var = PyArray_DATA((PyArrayObject *)sig_o); /* the variance, then its root */
    double *xf = dwork, *yf = dwork + npts, *cen = dwork + 2 * npts, *rho = cen + 2 * nfit;
    double *factor = rho + nfit, *work = factor + nfit;
    for (npy_intp j = 0; j < k; j++) {
        double s_a = sin(0.5 * np_min(middle[j], M_PI));
        est[j] = 2.0 * r_mean[j] * s_a / (1.0 - 0.25 * M_PI * s_a);
        double wd = d_hi[j] - d_lo[j];
        var[j] = wd * wd / 12.0; /* inf when a side is open */
    }
    if (nfit > 0) {
        npy_intp p0 = 0, q = 0, f = 0;
        for (npy_intp j = 0; j < k; j++) {
            npy_intp c = counts[j];
            if (c >= MIN_FIT_BEAMS) {
                memcpy(xf + q, x + p0, sizeof(double) * c);
                memcpy(yf + q, y + p0, sizeof(double) * c);
                cf[f++] = c;
                q += c;
            }
            p0 += c;
        }
        fit(xf, yf, cf, nfit, cen, rho, factor, ok, work, size);
        f = 0;
        for (npy_intp j = 0; j < k; j++) {
            if (counts[j] < MIN_FIT_BEAMS) continue;
            int ok_f = ok[f] && hypot(cen[2 * f], cen[2 * f + 1]) > r_mean[j];
            double d_fit = np_clip(2.0 * rho[f], d_lo[j], d_hi[j]);
            double var_fit = ok_f ? fit_var_scale * factor[f] : INFINITY;
            double var_ext = var[j];
            double w_fit = var_fit < var_ext ? 1.0 : 0.0; /* one of them infinite or zero */
            int both = isfinite(var_fit) && isfinite(var_ext) && var_fit > 0.0 && var_ext > 0.0;
            if (both) w_fit = var_ext / (var_ext + var_fit);
            est[j] = w_fit * d_fit + (1.0 - w_fit) * est[j];
            var[j] = both ? var_ext * var_fit / (var_ext + var_fit) : np_min(var_fit, var_ext);
            f++;
        }
    }
    for (npy_intp j = 0; j < k; j++) {
        est[j] = np_clip(est[j], d_lo[j], d_hi[j]);
        var[j] = sqrt(var[j]);
    }
    free(dwork);
    free(cf);
    free(ok);
    return Py_BuildValue("(NN)", est_o, sig_o);
}

/* --- module ------------------------------------------------------------------------- */
static PyMethodDef methods[] = {
    {"spike", spike, METH_VARARGS, spike_doc},
    {"cluster", cluster, METH_VARARGS, cluster_doc},
    {"fit_circles", fit_circles, METH_VARARGS, fit_circles_doc},
    {"rod_diameters", rod_diameters, METH_VARARGS, rod_diameters_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_detector_c",
    "Compiled hot path of agv_slam.detector (identical results to its numpy code).", -1,
    methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__detector_c(void)
{
    import_array();
    return PyModule_Create(&module);
}
