/* fmu_src._peak: the largest mount norm of a design over a stored basis, the optimiser's hot path.
 *
 * A peak output of a design is max over grid points p and mounts g of |u_gp|, where the three axes
 * of u_gp are the design's coefficients c_0..c_{n-1} contracted with a basis B (columns, axes,
 * mounts, points). Every point is computed with the same arithmetic as the numpy fallback in
 * fmu_src/peak.py, so that the two give the same doubles:
 *
 *     u_a = c_0 B_0a; u_a = u_a + c_k B_ka for k = 1..n-1 (in that order)
 *     s   = (u_x u_x + u_y u_y) + u_z u_z,   peak = sqrt(max s)
 *
 * (compiled with -ffp-contract=off: no fused multiply-add). A NaN anywhere gives NaN, as numpy's
 * max does.
 *
 * CyclePeak(basis, points) keeps a whole cycle's basis (C-contiguous float64, (columns, 3 * 3 *
 * points), ordered column, axis, mount, point) and a bound per block of BLOCK + 1 consecutive
 * points p = f..l of one mount. Within the block each column is the straight line between its
 * end points plus a residual; for each column k, R_k is the residual's largest norm and M_k the
 * largest norm of the column over the block. For any design, every point of the block has, as
 * computed,
 *
 *     |u_p| <= max(|u_f|, |u_l|) + sum_k |c_k| (R_k + MARGIN M_k)
 *
 * (the exact u_p is the design's straight line plus its residual, and a norm along a straight
 * line is largest at an end; MARGIN covers the rounding of the computed values and of the bound by
 * orders of magnitude). R_k shrinks with the square of the block's length: a smooth response is
 * nearly straight over BLOCK steps. The end points are computed first; a block whose bound lies
 * below the largest value found is skipped, every other block is computed point by point. The
 * result is the maximum over every point, exactly.
 *
 * window_peak(basis, coefficients) is the same arithmetic over any strided (columns, mounts, 3,
 * m) view (Trajectory.basis's layout), every point computed: the windows of a run that reads its
 * peaks mid-cycle, so that a peak does not depend on how a run was cut into steps.
 *
 * Limited API (3.11): one binary per platform for every CPython from 3.11. */
#ifndef Py_LIMITED_API
#define Py_LIMITED_API 0x030B0000
#endif
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define BLOCK 16         /* steps of one mount per block */
#define MARGIN 1e-9      /* relative to a block's norms: far above the rounding of 9 products */
#define SKIP_FACTOR (1.0 - 1e-12) /* a block is skipped only well below the best value */
#define AXES 3
#define MAX_COLUMNS 16

typedef struct {
    PyObject_HEAD
    Py_buffer view;
    int has_view;
    Py_ssize_t columns, mounts, points, row; /* row = AXES * mounts * points doubles per column */
    Py_ssize_t blocks_per_mount, blocks;
    /* The basis again, laid out so that the loops over blocks and over a block's points are
     * contiguous (vectorised, independent chains): */
    Py_ssize_t ends;   /* end points: blocks + mounts (a block's last point is the next one's first) */
    double *weight; /* [columns][blocks]: R_k + MARGIN M_k */
    double *reps;   /* [columns][AXES][ends]: the end points, mount by mount */
    double *packed; /* [blocks][columns][AXES][BLOCK]: the points f..l-1 of each block (padded with zeros) */
    int prunable;   /* every basis value finite */
} CyclePeak;

static int read_coefficients(PyObject *object, double *c, Py_ssize_t limit, Py_ssize_t *n)
{
    Py_buffer b;
    if (PyObject_GetBuffer(object, &b, PyBUF_FORMAT | PyBUF_ND) < 0) return -1;
    int ok = b.ndim == 1 && b.itemsize == (Py_ssize_t)sizeof(double) && b.format && strcmp(b.format, "d") == 0 &&
             b.shape[0] >= 1 && b.shape[0] <= limit;
    if (ok) {
        *n = b.shape[0];
        memcpy(c, b.buf, (size_t)*n * sizeof(double));
    }
    PyBuffer_Release(&b);
    if (!ok) {
        PyErr_Format(PyExc_ValueError, "coefficients must be a contiguous float64 vector of 1 to %zd values", limit);
        return -1;
    }
    return 0;
}

/* s of one point: columns `stride` apart, axes `axis` apart. The one formula (header). */
static inline double squared_norm(const double *base, Py_ssize_t stride, Py_ssize_t axis, const double *c,
                                  Py_ssize_t n)
{
    double u[AXES];
    for (int a = 0; a < AXES; ++a) {
        const double *p = base + a * axis;
        double v = c[0] * p[0];
        for (Py_ssize_t k = 1; k < n; ++k) v = v + c[k] * p[k * stride];
        u[a] = v;
    }
    double s = u[0] * u[0] + u[1] * u[1];
    return s + u[2] * u[2];
}

/* s of `count` points at once, the same formula per point: basis[k][a][p] at k * stride + a *
 * axis + p; u holds AXES * count doubles of work space. */
static void squared_norms(const double *basis, Py_ssize_t stride, Py_ssize_t axis, Py_ssize_t count,
                          const double *c, Py_ssize_t n, double *u, double *s)
{
    for (int a = 0; a < AXES; ++a) {
        double *v = u + a * count;
        const double *column = basis + a * axis;
        for (Py_ssize_t p = 0; p < count; ++p) v[p] = c[0] * column[p];
        for (Py_ssize_t k = 1; k < n; ++k) {
            const double *x = column + k * stride;
            double ck = c[k];
            for (Py_ssize_t p = 0; p < count; ++p) v[p] = v[p] + ck * x[p];
        }
    }
    const double *x = u, *y = u + count, *z = u + 2 * count;
    for (Py_ssize_t p = 0; p < count; ++p) {
        double t = x[p] * x[p] + y[p] * y[p];
        s[p] = t + z[p] * z[p];
    }
}

static void CyclePeak_dealloc(PyObject *self_object)
{
    CyclePeak *self = (CyclePeak *)self_object;
    if (self->has_view) PyBuffer_Release(&self->view);
    free(self->weight);
    free(self->reps);
    free(self->packed);
    PyTypeObject *type = Py_TYPE(self_object);
    freefunc tp_free = (freefunc)PyType_GetSlot(type, Py_tp_free);
    tp_free(self_object);
    Py_DECREF(type);
}

static int CyclePeak_init(PyObject *self_object, PyObject *args, PyObject *kwargs)
{
    CyclePeak *self = (CyclePeak *)self_object;
    PyObject *basis;
    Py_ssize_t points, mounts = 3;
    static char *keywords[] = {"basis", "points", "mounts", NULL};
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "On|n", keywords, &basis, &points, &mounts)) return -1;
    if (self->has_view) {
        PyErr_SetString(PyExc_TypeError, "CyclePeak is initialised once");
        return -1;
    }
    if (PyObject_GetBuffer(basis, &self->view, PyBUF_FORMAT | PyBUF_C_CONTIGUOUS) < 0) return -1;
    self->has_view = 1;
    Py_buffer *v = &self->view;
    if (v->ndim != 2 || v->itemsize != (Py_ssize_t)sizeof(double) || !v->format || strcmp(v->format, "d") != 0 ||
        points < 1 || mounts < 1 || v->shape[1] != AXES * mounts * points || v->shape[0] < 1 ||
        v->shape[0] > MAX_COLUMNS) {
        PyErr_SetString(PyExc_ValueError, "basis must be C-contiguous float64 (columns <= 16, 3 * mounts * points)");
        return -1;
    }
    Py_ssize_t columns = self->columns = v->shape[0];
    self->mounts = mounts;
    self->points = points;
    self->row = v->shape[1];
    /* blocks of BLOCK steps; a one-point cycle is one block of no steps */
    Py_ssize_t per_mount = self->blocks_per_mount = points > 1 ? (points - 1 + BLOCK - 1) / BLOCK : 1;
    Py_ssize_t blocks = self->blocks = per_mount * mounts, ends = self->ends = blocks + mounts;
    self->weight = malloc((size_t)(columns * blocks) * sizeof(double));
    self->reps = malloc((size_t)(columns * AXES * ends) * sizeof(double));
    self->packed = calloc((size_t)(blocks * columns * AXES * BLOCK), sizeof(double));
    if (!self->weight || !self->reps || !self->packed) {
        PyErr_NoMemory();
        return -1;
    }
    const double *b = v->buf;
    Py_ssize_t axis = mounts * points;
    self->prunable = 1;
    for (Py_ssize_t i = 0; i < columns * self->row; ++i)
        if (!isfinite(b[i])) self->prunable = 0;
    for (Py_ssize_t k = 0; k < columns; ++k) {
        for (Py_ssize_t g = 0; g < mounts; ++g) {
            const double *column = b + k * self->row + g * points;
            for (Py_ssize_t q = 0; q <= per_mount; ++q) { /* the end points of this mount's blocks */
                Py_ssize_t p = q * BLOCK < points - 1 ? q * BLOCK : points - 1;
                for (int a = 0; a < AXES; ++a) self->reps[(k * AXES + a) * ends + g * (per_mount + 1) + q] = column[a * axis + p];
            }
            for (Py_ssize_t q = 0; q < per_mount; ++q) {
                Py_ssize_t block = g * per_mount + q;
                Py_ssize_t first = q * BLOCK, last = first + BLOCK < points - 1 ? first + BLOCK : points - 1;
                double residual = 0.0, magnitude = 0.0;
                for (Py_ssize_t p = first; p <= last; ++p) {
                    double lambda = last > first ? (double)(p - first) / (double)(last - first) : 0.0;
                    double r2 = 0.0, m2 = 0.0;
                    for (int a = 0; a < AXES; ++a) {
                        const double *x = column + a * axis;
                        double r = x[p] - ((1.0 - lambda) * x[first] + lambda * x[last]);
                        r2 += r * r;
                        m2 += x[p] * x[p];
                        if (p < last || last == first)
                            self->packed[((block * columns + k) * AXES + a) * BLOCK + (p - first)] = x[p];
                    }
                    residual = r2 > residual ? r2 : residual;
                    magnitude = m2 > magnitude ? m2 : magnitude;
                }
                /* the residual's rounding is of the order of the magnitude's: MARGIN covers it */
                self->weight[k * blocks + block] = sqrt(residual) * (1.0 + 1e-12) + MARGIN * sqrt(magnitude);
            }
        }
    }
    return 0;
}

/* max of s[0..count) (s >= 0 or NaN): NaN if any is NaN (an overflow, inf - inf), as numpy's max
 * gives; four running maxima, so that the loop is not one chain of dependent comparisons. */
static double largest(const double *s, Py_ssize_t count)
{
    double m[4] = {0.0, 0.0, 0.0, 0.0};
    int nan_seen = 0;
    Py_ssize_t p = 0;
    for (; p + 4 <= count; p += 4)
        for (int j = 0; j < 4; ++j) {
            double x = s[p + j];
            nan_seen |= x != x;
            m[j] = x > m[j] ? x : m[j];
        }
    for (; p < count; ++p) {
        nan_seen |= s[p] != s[p];
        m[0] = s[p] > m[0] ? s[p] : m[0];
    }
    if (nan_seen) return NAN;
    double a = m[0] > m[1] ? m[0] : m[1], b = m[2] > m[3] ? m[2] : m[3];
    return a > b ? a : b;
}

/* The end points' s and each block's bound; the largest end point s (NaN if one is NaN).
 * `work` holds (AXES + 1) * ends doubles. */
static double bounds(const CyclePeak *self, const double *c, Py_ssize_t n, double *work, double *bound)
{
    Py_ssize_t blocks = self->blocks, ends = self->ends, per_mount = self->blocks_per_mount;
    double *s = work + AXES * ends;
    squared_norms(self->reps, AXES * ends, ends, ends, c, n, work, s);
    double best = largest(s, ends);
    if (isnan(best)) return best;
    for (Py_ssize_t e = 0; e < ends; ++e) s[e] = sqrt(s[e]);
    for (Py_ssize_t g = 0; g < self->mounts; ++g) {
        const double *end = s + g * (per_mount + 1);
        double *out = bound + g * per_mount;
        for (Py_ssize_t q = 0; q < per_mount; ++q) out[q] = end[q] > end[q + 1] ? end[q] : end[q + 1];
    }
    for (Py_ssize_t k = 0; k < n; ++k) {
        const double *w = self->weight + k * blocks;
        double ck = fabs(c[k]);
        for (Py_ssize_t b = 0; b < blocks; ++b) bound[b] += ck * w[b];
    }
    return best;
}

/* peak(coefficients): the largest norm over every point of the cycle (see the header). */
static PyObject *CyclePeak_peak(PyObject *self_object, PyObject *coefficients)
{
    CyclePeak *self = (CyclePeak *)self_object;
    double c[MAX_COLUMNS];
    Py_ssize_t n;
    if (read_coefficients(coefficients, c, self->columns, &n) < 0) return NULL;
    int finite = self->prunable;
    for (Py_ssize_t k = 0; k < n; ++k)
        if (!isfinite(c[k])) finite = 0;
    if (!finite) { /* no bound holds: every point, NaN propagated */
        const double *b = self->view.buf;
        Py_ssize_t stride = self->row, axis = self->mounts * self->points, points = self->points;
        double best = 0.0;
        for (Py_ssize_t g = 0; g < self->mounts; ++g)
            for (Py_ssize_t p = 0; p < points; ++p) {
                double s = squared_norm(b + g * points + p, stride, axis, c, n);
                if (isnan(s)) return PyFloat_FromDouble(s);
                if (s > best) best = s;
            }
        return PyFloat_FromDouble(sqrt(best));
    }
    Py_ssize_t blocks = self->blocks, columns = self->columns;
    Py_ssize_t need = (AXES + 1) * self->ends + blocks;
    double stack[2048]; /* 16 KB: a cycle of up to about 7,000 steps per mount needs no allocation */
    double *work = need <= 2048 ? stack : malloc((size_t)need * sizeof(double));
    if (!work) return PyErr_NoMemory();
    double *bound = work + (AXES + 1) * self->ends;
    double best = bounds(self, c, n, work, bound);
    if (!isnan(best)) {
        double threshold = sqrt(best) * SKIP_FACTOR, u[AXES * BLOCK], s[BLOCK];
        for (Py_ssize_t b = 0; b < blocks; ++b) {
            if (bound[b] < threshold) continue;
            squared_norms(self->packed + b * columns * AXES * BLOCK, AXES * BLOCK, BLOCK, BLOCK, c, n, u, s);
            double found = largest(s, BLOCK);
            if (isnan(found)) {
                best = found;
                break;
            }
            if (found > best) {
                best = found;
                threshold = sqrt(best) * SKIP_FACTOR;
            }
        }
    }
    if (work != stack) free(work);
    return PyFloat_FromDouble(isnan(best) ? best : sqrt(best));
}

/* blocks_computed(coefficients): (blocks whose bound reaches the largest representative, blocks),
 * at most what peak() computes point by point (for docs/performance.md). */
static PyObject *CyclePeak_blocks_computed(PyObject *self_object, PyObject *coefficients)
{
    CyclePeak *self = (CyclePeak *)self_object;
    double c[MAX_COLUMNS];
    Py_ssize_t n;
    if (read_coefficients(coefficients, c, self->columns, &n) < 0) return NULL;
    double *work = malloc((size_t)((AXES + 1) * self->ends + self->blocks) * sizeof(double));
    if (!work) return PyErr_NoMemory();
    double *bound = work + (AXES + 1) * self->ends;
    double best = bounds(self, c, n, work, bound);
    Py_ssize_t computed = 0;
    for (Py_ssize_t b = 0; b < self->blocks; ++b)
        if (!(bound[b] < sqrt(best) * SKIP_FACTOR)) ++computed;
    free(work);
    return Py_BuildValue("nn", computed, self->blocks);
}

/* window_peak(basis, coefficients): every point of a strided (columns, mounts, 3, m) float64 view. */
static PyObject *window_peak(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    (void)module;
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "window_peak(basis, coefficients)");
        return NULL;
    }
    double c[MAX_COLUMNS];
    Py_ssize_t n;
    if (read_coefficients(args[1], c, MAX_COLUMNS, &n) < 0) return NULL;
    Py_buffer v;
    if (PyObject_GetBuffer(args[0], &v, PyBUF_FORMAT | PyBUF_STRIDES) < 0) return NULL;
    PyObject *result = NULL;
    if (v.ndim != 4 || v.itemsize != (Py_ssize_t)sizeof(double) || !v.format || strcmp(v.format, "d") != 0 ||
        v.shape[0] < n || v.shape[2] != AXES) {
        PyErr_SetString(PyExc_ValueError, "basis must be a float64 (columns >= len(coefficients), mounts, 3, m) view");
        goto done;
    }
    Py_ssize_t d = (Py_ssize_t)sizeof(double);
    if (v.strides[0] % d || v.strides[1] % d || v.strides[2] % d || v.strides[3] % d) {
        PyErr_SetString(PyExc_ValueError, "basis strides must be whole doubles");
        goto done;
    }
    Py_ssize_t stride = v.strides[0] / d, mount = v.strides[1] / d, axis = v.strides[2] / d, step = v.strides[3] / d;
    const double *b = v.buf;
    double best = 0.0;
    for (Py_ssize_t g = 0; g < v.shape[1]; ++g)
        for (Py_ssize_t p = 0; p < v.shape[3]; ++p) {
            double s = squared_norm(b + g * mount + p * step, stride, axis, c, n);
            if (isnan(s)) {
                result = PyFloat_FromDouble(s);
                goto done;
            }
            if (s > best) best = s;
        }
    result = PyFloat_FromDouble(sqrt(best));
done:
    PyBuffer_Release(&v);
    return result;
}

static PyMethodDef CyclePeak_methods[] = {
    {"peak", CyclePeak_peak, METH_O, "peak(coefficients) -> the largest mount norm over the cycle"},
    {"blocks_computed", CyclePeak_blocks_computed, METH_O,
     "blocks_computed(coefficients) -> (blocks computed point by point, blocks)"},
    {NULL, NULL, 0, NULL},
};

static PyType_Slot CyclePeak_slots[] = {
    {Py_tp_doc, "CyclePeak(basis, points, mounts=3): a cycle's basis and its block bounds"},
    {Py_tp_init, CyclePeak_init},
    {Py_tp_dealloc, CyclePeak_dealloc},
    {Py_tp_methods, CyclePeak_methods},
    {Py_tp_new, PyType_GenericNew},
    {0, NULL},
};

static PyType_Spec CyclePeak_spec = {"_peak.CyclePeak", sizeof(CyclePeak), 0, Py_TPFLAGS_DEFAULT, CyclePeak_slots};

static PyMethodDef module_methods[] = {
    {"window_peak", (PyCFunction)(void (*)(void))window_peak, METH_FASTCALL,
     "window_peak(basis, coefficients) -> the largest mount norm over every point of the view"},
    {NULL, NULL, 0, NULL},
};

static int module_exec(PyObject *module)
{
    PyObject *type = PyType_FromSpec(&CyclePeak_spec);
    if (!type) return -1;
    if (PyModule_AddObject(module, "CyclePeak", type) < 0) {
        Py_DECREF(type);
        return -1;
    }
    return PyModule_AddIntConstant(module, "BLOCK", BLOCK);
}

static PyModuleDef_Slot module_slots[] = {{Py_mod_exec, module_exec}, {0, NULL}};

static struct PyModuleDef module_definition = {
    PyModuleDef_HEAD_INIT, "_peak", "Peak mount norms of a design over a stored basis (fmu_src/native/peak.c)",
    0, module_methods, module_slots, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__peak(void) { return PyModuleDef_Init(&module_definition); }
