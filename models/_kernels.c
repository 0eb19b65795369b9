/* Compiled kernels of handlab's control tick: the streaming signal chain
 * (handlab.models.signal), the hand's velocity clip and finger means, and the recorder's row
 * writes.
 *
 * One call runs a whole block through every stage of a chain, in place, so that a control
 * tick pays one call instead of a dozen NumPy calls on a (10, 2) block. Each stage does the
 * same floating-point operations, in the same order, as the NumPy path in signal.py (and
 * SciPy's sosfilt kernel for the IIR sections), so both paths give identical numbers; the
 * build turns floating-point contraction off so that no multiply-add is fused behind them.
 *
 * The arrays travel through the buffer protocol: no NumPy C API, nothing to build against.
 *
 * chain_inplace(x, program)
 *     x: writable C-contiguous float64 buffer, shape (n_samples, n_channels).
 *     program: tuple of stages, each a tuple whose first item is a stage code:
 *         (0, sos, zi)              IIR cascade: sos (n_sections, 6), zi (n_channels, n_sections, 2)
 *         (1, ring, c_last, pos, k) moving RMS: y = sqrt(window sum of x*x) * k
 *         (2, ring, c_last, pos, k) moving MAV: y = (window sum of |x|) * k
 *         (3,)                      |x|
 *         (4, k)                    x * k
 *     ring (window, n_channels) float64, c_last (n_channels,) float64, pos (1,) int64; the
 *     state arrays are updated in place.
 */

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

enum { ST_SOS = 0, ST_RMS = 1, ST_MAV = 2, ST_ABS = 3, ST_SCALE = 4 };

#define MAX_VIEWS 4

static int
get_view(PyObject *obj, Py_buffer *view, int ndim, char kind, const char *what)
{
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0) {
        PyErr_Format(PyExc_ValueError, "%s must be a writable C-contiguous array", what);
        return -1;
    }
    const char *f = view->format ? view->format : "B";
    if (*f == '<' || *f == '=' || *f == '@') f++;
    int ok = view->itemsize == 8 && f[1] == '\0' &&
             (kind == 'd' ? f[0] == 'd' : (f[0] == 'l' || f[0] == 'q'));
    if (!ok || view->ndim != ndim) {
        PyErr_Format(PyExc_ValueError, "%s must be a %d-dimensional %s array", what, ndim,
                     kind == 'd' ? "float64" : "int64");
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

static void
release(Py_buffer *views, int n)
{
    for (int i = 0; i < n; i++) PyBuffer_Release(&views[i]);
}

/* IIR cascade, direct form II transposed: SciPy's _sosfilt, channel by channel. */
static void
run_sos(double *x, Py_ssize_t n, Py_ssize_t nch, const double *sos, Py_ssize_t nsec, double *zi)
{
    for (Py_ssize_t c = 0; c < nch; c++) {
        double *z = zi + c * nsec * 2;
        for (Py_ssize_t i = 0; i < n; i++) {
            double x_cur = x[i * nch + c];
            for (Py_ssize_t s = 0; s < nsec; s++) {
                const double *b = sos + s * 6;
                double x_new = b[0] * x_cur + z[2 * s];
                z[2 * s] = (b[1] * x_cur - b[4] * x_new) + z[2 * s + 1];
                z[2 * s + 1] = b[2] * x_cur - b[5] * x_new;
                x_cur = x_new;
            }
            x[i * nch + c] = x_cur;
        }
    }
}

/* Moving window sum over the last w samples, as _StreamingWindow: ring holds the running
 * cumulative sums C of the last w samples, the window sum is C[i] - C[i - w]; when the ring
 * wraps, the newest C is subtracted from the whole ring and C restarts from zero. */
static void
run_window(double *x, Py_ssize_t n, Py_ssize_t nch, int square, double k, double *ring,
           Py_ssize_t w, double *c_last, long long *pos_io)
{
    Py_ssize_t pos = (Py_ssize_t)*pos_io;
    for (Py_ssize_t i = 0; i < n; i++) {
        double *row = x + i * nch;
        double *slot = ring + pos * nch;
        for (Py_ssize_t c = 0; c < nch; c++) {
            double v = square ? row[c] * row[c] : fabs(row[c]);
            double cum = v + c_last[c];
            double sum = cum - slot[c];
            slot[c] = cum;
            c_last[c] = cum;
            row[c] = square ? sqrt(sum) * k : sum * k;
        }
        pos++;
        if (pos == w) {
            pos = 0;
            for (Py_ssize_t j = 0; j < w * nch; j++) ring[j] -= c_last[j % nch];
            for (Py_ssize_t c = 0; c < nch; c++) c_last[c] = 0.0;
        }
    }
    *pos_io = (long long)pos;
}

static int
stage_double(PyObject *stage, Py_ssize_t index, double *out, const char *what)
{
    double v = PyFloat_AsDouble(PyTuple_GET_ITEM(stage, index));
    if (v == -1.0 && PyErr_Occurred()) {
        PyErr_Format(PyExc_ValueError, "%s must be a number", what);
        return -1;
    }
    *out = v;
    return 0;
}

static PyObject *
chain_inplace(PyObject *self, PyObject *args)
{
    PyObject *xobj, *program;
    if (!PyArg_ParseTuple(args, "OO!:chain_inplace", &xobj, &PyTuple_Type, &program))
        return NULL;
    Py_buffer xv;
    if (get_view(xobj, &xv, 2, 'd', "x") < 0) return NULL;
    Py_ssize_t n = xv.shape[0], nch = xv.shape[1];
    double *x = (double *)xv.buf;
    Py_ssize_t nstages = PyTuple_GET_SIZE(program);
    for (Py_ssize_t si = 0; si < nstages; si++) {
        PyObject *stage = PyTuple_GET_ITEM(program, si);
        if (!PyTuple_Check(stage) || PyTuple_GET_SIZE(stage) < 1) {
            PyErr_SetString(PyExc_ValueError, "every stage must be a non-empty tuple");
            goto fail;
        }
        long code = PyLong_AsLong(PyTuple_GET_ITEM(stage, 0));
        if (code == -1 && PyErr_Occurred()) goto fail;
        Py_ssize_t size = PyTuple_GET_SIZE(stage);
        Py_buffer v[MAX_VIEWS];
        int nv = 0;
        double k;
        switch (code) {
        case ST_SOS:
            if (size != 3) goto bad_size;
            if (get_view(PyTuple_GET_ITEM(stage, 1), &v[nv], 2, 'd', "sos") < 0) goto fail;
            nv++;
            if (get_view(PyTuple_GET_ITEM(stage, 2), &v[nv], 3, 'd', "zi") < 0) goto fail_v;
            nv++;
            if (v[0].shape[1] != 6 || v[1].shape[0] != nch || v[1].shape[1] != v[0].shape[0]
                || v[1].shape[2] != 2) {
                PyErr_SetString(PyExc_ValueError, "sos must be (n_sections, 6) and zi "
                                "(n_channels, n_sections, 2)");
                goto fail_v;
            }
            run_sos(x, n, nch, (const double *)v[0].buf, v[0].shape[0], (double *)v[1].buf);
            break;
        case ST_RMS:
        case ST_MAV:
            if (size != 5) goto bad_size;
            if (stage_double(stage, 4, &k, "the window scale") < 0) goto fail;
            if (get_view(PyTuple_GET_ITEM(stage, 1), &v[nv], 2, 'd', "ring") < 0) goto fail;
            nv++;
            if (get_view(PyTuple_GET_ITEM(stage, 2), &v[nv], 1, 'd', "c_last") < 0) goto fail_v;
            nv++;
            if (get_view(PyTuple_GET_ITEM(stage, 3), &v[nv], 1, 'i', "pos") < 0) goto fail_v;
            nv++;
            {
                Py_ssize_t w = v[0].shape[0];
                long long *pos = (long long *)v[2].buf;
                if (v[0].shape[1] != nch || v[1].shape[0] != nch || v[2].shape[0] != 1
                    || w < 1 || *pos < 0 || *pos >= w) {
                    PyErr_SetString(PyExc_ValueError, "ring must be (window, n_channels), "
                                    "c_last (n_channels,) and pos (1,) within the window");
                    goto fail_v;
                }
                run_window(x, n, nch, code == ST_RMS, k, (double *)v[0].buf, w,
                           (double *)v[1].buf, pos);
            }
            break;
        case ST_ABS:
            for (Py_ssize_t j = 0; j < n * nch; j++) x[j] = fabs(x[j]);
            break;
        case ST_SCALE:
            if (size != 2) goto bad_size;
            if (stage_double(stage, 1, &k, "the scale factor") < 0) goto fail;
            for (Py_ssize_t j = 0; j < n * nch; j++) x[j] = x[j] * k;
            break;
        default:
            PyErr_Format(PyExc_ValueError, "unknown stage code %ld", code);
            goto fail;
        }
        release(v, nv);
        continue;
    fail_v:
        release(v, nv);
        goto fail;
    bad_size:
        PyErr_Format(PyExc_ValueError, "stage %zd (code %ld) has %zd items", si, code, size);
        goto fail;
    }
    PyBuffer_Release(&xv);
    Py_RETURN_NONE;
fail:
    PyBuffer_Release(&xv);
    return NULL;
}

/* ---------------------------------------------------------------- the control tick's helpers */

/* clip_floats(values, vmax) -> list: each number clipped to [-vmax, vmax], a non-finite one
 * (a controller fault) 0.0; the same floats as HandLimits.clip_velocity's NumPy-free path. */
static PyObject *
clip_floats(PyObject *self, PyObject *args)
{
    PyObject *values;
    double vmax;
    if (!PyArg_ParseTuple(args, "O!d:clip_floats", &PyList_Type, &values, &vmax)) return NULL;
    Py_ssize_t n = PyList_GET_SIZE(values);
    PyObject *out = PyList_New(n);
    if (out == NULL) return NULL;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *item = PyList_GET_ITEM(values, i);
        double x = PyFloat_AsDouble(item);
        if (x == -1.0 && PyErr_Occurred()) {
            Py_DECREF(out);
            return NULL;
        }
        double y = isfinite(x) ? (x < -vmax ? -vmax : (x > vmax ? vmax : x)) : 0.0;
        PyObject *f;
        if (y == x && PyFloat_CheckExact(item)) {
            Py_INCREF(item);
            f = item;
        } else if ((f = PyFloat_FromDouble(y)) == NULL) {
            Py_DECREF(out);
            return NULL;
        }
        PyList_SET_ITEM(out, i, f);
    }
    return out;
}

/* means_of_three(values) -> list: the mean of each run of three numbers, kept between the
 * three (a rounded sum can put the mean of three equal numbers a bit above them); the same
 * floats as SimHandModel.command. */
static PyObject *
means_of_three(PyObject *self, PyObject *args)
{
    PyObject *values;
    if (!PyArg_ParseTuple(args, "O!:means_of_three", &PyList_Type, &values)) return NULL;
    Py_ssize_t n = PyList_GET_SIZE(values);
    if (n % 3 != 0) {
        PyErr_Format(PyExc_ValueError, "expected a multiple of 3 values, got %zd", n);
        return NULL;
    }
    PyObject *out = PyList_New(n / 3);
    if (out == NULL) return NULL;
    for (Py_ssize_t i = 0; i < n; i += 3) {
        double v[3];
        for (int j = 0; j < 3; j++) {
            v[j] = PyFloat_AsDouble(PyList_GET_ITEM(values, i + j));
            if (v[j] == -1.0 && PyErr_Occurred()) {
                Py_DECREF(out);
                return NULL;
            }
        }
        double a = v[0], b = v[1], c = v[2];
        double m = (a + b + c) / 3.0;
        if (m < a && m < b && m < c) {
            m = a < b ? a : b;
            m = c < m ? c : m;
        } else if (m > a && m > b && m > c) {
            m = a > b ? a : b;
            m = c > m ? c : m;
        }
        PyObject *f = PyFloat_FromDouble(m);
        if (f == NULL) {
            Py_DECREF(out);
            return NULL;
        }
        PyList_SET_ITEM(out, i / 3, f);
    }
    return out;
}

/* A recording buffer's rows: float32 or float64, C-contiguous, (capacity, n_channels). */
static int
get_rows(PyObject *obj, Py_buffer *view, int *is_f32)
{
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0)
        return -1;
    const char *f = view->format ? view->format : "B";
    if (*f == '<' || *f == '=' || *f == '@') f++;
    if (view->ndim != 2 || f[1] != '\0' || !((f[0] == 'd' && view->itemsize == 8) ||
                                              (f[0] == 'f' && view->itemsize == 4))) {
        PyErr_SetString(PyExc_TypeError, "rows must be a 2-dimensional float32 or float64 array");
        PyBuffer_Release(view);
        return -1;
    }
    *is_f32 = f[0] == 'f';
    return 0;
}

/* The rows and the times of a recording buffer, both acquired (or neither, with an error). */
static int
get_rows_times(PyObject *rows_obj, PyObject *times_obj, Py_buffer *v, int *is_f32)
{
    if (get_rows(rows_obj, &v[0], is_f32) < 0) return -1;
    if (get_view(times_obj, &v[1], 1, 'd', "times") < 0) {
        PyBuffer_Release(&v[0]);
        return -1;
    }
    return 0;
}

/* put_row(rows, times, n, t, row): rows[n] = row (a list or tuple of numbers), times[n] = t. */
static PyObject *
put_row(PyObject *self, PyObject *args)
{
    PyObject *rows_obj, *times_obj, *row;
    Py_ssize_t n;
    double t;
    if (!PyArg_ParseTuple(args, "OOndO:put_row", &rows_obj, &times_obj, &n, &t, &row))
        return NULL;
    /* a list or tuple of numbers, or one number (a one-channel stream) */
    int scalar = PyFloat_CheckExact(row) || PyLong_CheckExact(row);
    if (!scalar && !PyList_CheckExact(row) && !PyTuple_CheckExact(row)) {
        PyErr_SetString(PyExc_TypeError, "row must be a list, a tuple or a number");
        return NULL;
    }
    Py_buffer v[2];
    int f32;
    if (get_rows_times(rows_obj, times_obj, v, &f32) < 0) return NULL;
    Py_buffer *rv = &v[0], *tv = &v[1];
    Py_ssize_t nch = rv->shape[1];
    PyObject **items = scalar ? &row : PySequence_Fast_ITEMS(row);
    Py_ssize_t size = scalar ? 1 : PySequence_Fast_GET_SIZE(row);
    if (size != nch || n < 0 || n >= rv->shape[0] || n >= tv->shape[0]) {
        PyErr_Format(PyExc_ValueError, "a row of %zd values at %zd does not fit rows of shape "
                     "(%zd, %zd)", size, n, rv->shape[0], nch);
        goto fail;
    }
    for (Py_ssize_t c = 0; c < nch; c++) {
        double x = PyFloat_AsDouble(items[c]);
        if (x == -1.0 && PyErr_Occurred()) goto fail;
        if (f32) ((float *)rv->buf)[n * nch + c] = (float)x;
        else ((double *)rv->buf)[n * nch + c] = x;
    }
    ((double *)tv->buf)[n] = t;
    release(v, 2);
    Py_RETURN_NONE;
fail:
    release(v, 2);
    return NULL;
}

/* put_block(rows, times, n, t, block): rows[n:n+k] = block (float64, (k, n_channels)),
 * times[n:n+k] = t (float64, (k,)). */
static PyObject *
put_block(PyObject *self, PyObject *args)
{
    PyObject *rows_obj, *times_obj, *t_obj, *block_obj;
    Py_ssize_t n;
    if (!PyArg_ParseTuple(args, "OOnOO:put_block", &rows_obj, &times_obj, &n, &t_obj,
                          &block_obj))
        return NULL;
    Py_buffer v[4];
    int nv = 0, f32;
    if (get_rows_times(rows_obj, times_obj, v, &f32) < 0) return NULL;
    nv = 2;
    if (PyObject_GetBuffer(t_obj, &v[nv], PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) goto fail;
    nv++;
    if (PyObject_GetBuffer(block_obj, &v[nv], PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) goto fail;
    nv++;
    Py_ssize_t nch = v[0].shape[1];
    const char *ft = v[2].format ? v[2].format : "B", *fb = v[3].format ? v[3].format : "B";
    if (*ft == '<' || *ft == '=') ft++;
    if (*fb == '<' || *fb == '=') fb++;
    if (strcmp(ft, "d") != 0 || strcmp(fb, "d") != 0 || v[2].ndim != 1 || v[3].ndim != 2) {
        PyErr_SetString(PyExc_TypeError, "t and block must be float64 arrays of 1 and 2 "
                        "dimensions");
        goto fail;
    }
    Py_ssize_t k = v[2].shape[0];
    if (v[3].shape[0] != k || v[3].shape[1] != nch || n < 0 || n + k > v[0].shape[0]
        || n + k > v[1].shape[0]) {
        PyErr_Format(PyExc_ValueError, "a block of shape (%zd, %zd) with %zd times at %zd does "
                     "not fit rows of shape (%zd, %zd)", v[3].shape[0], v[3].shape[1], k, n,
                     v[0].shape[0], nch);
        goto fail;
    }
    const double *src = (const double *)v[3].buf;
    if (f32) {
        float *dst = (float *)v[0].buf + n * nch;
        for (Py_ssize_t j = 0; j < k * nch; j++) dst[j] = (float)src[j];
    } else {
        memcpy((double *)v[0].buf + n * nch, src, (size_t)(k * nch) * sizeof(double));
    }
    memcpy((double *)v[1].buf + n, v[2].buf, (size_t)k * sizeof(double));
    release(v, nv);
    Py_RETURN_NONE;
fail:
    release(v, nv);
    return NULL;
}

/* hand_closure_step(q, q_ref, q_contact, qdot_ref, dt, q_max, alpha): one step of the
 * simulated hand's servos, in place on the lists q and q_ref (SimHandModel.step's loop):
 * the reference integrates its velocity within [0, q_max]; each finger follows it with a
 * first-order lag, stopped at the object's contact closure. */
static PyObject *
hand_closure_step(PyObject *self, PyObject *args)
{
    PyObject *q, *q_ref, *qc, *qdot;
    double dt, qmax, a;
    if (!PyArg_ParseTuple(args, "O!O!O!O!ddd:hand_closure_step", &PyList_Type, &q, &PyList_Type,
                          &q_ref, &PyList_Type, &qc, &PyList_Type, &qdot, &dt, &qmax, &a))
        return NULL;
    Py_ssize_t n = PyList_GET_SIZE(qdot);
    if (PyList_GET_SIZE(q) < n || PyList_GET_SIZE(q_ref) < n || PyList_GET_SIZE(qc) < n) {
        PyErr_SetString(PyExc_ValueError, "q, q_ref and q_contact need one value per finger");
        return NULL;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        double v = PyFloat_AsDouble(PyList_GET_ITEM(qdot, i));
        double r0 = PyFloat_AsDouble(PyList_GET_ITEM(q_ref, i));
        double c = PyFloat_AsDouble(PyList_GET_ITEM(qc, i));
        double qi = PyFloat_AsDouble(PyList_GET_ITEM(q, i));
        if (PyErr_Occurred()) return NULL;
        double r = r0 + v * dt;
        r = r < 0.0 ? 0.0 : (r > qmax ? qmax : r);
        double target = r < c ? r : c;
        qi = qi + a * (target - qi);
        PyObject *rf = PyFloat_FromDouble(r), *qf = PyFloat_FromDouble(qi);
        if (rf == NULL || qf == NULL) {
            Py_XDECREF(rf);
            Py_XDECREF(qf);
            return NULL;
        }
        PyList_SetItem(q_ref, i, rf);   /* steals the references, drops the old floats */
        PyList_SetItem(q, i, qf);
    }
    Py_RETURN_NONE;
}

/* put_group_row(rows, times, n, t, offsets, directions, magnitudes): rows[n][j] = offsets[j]
 * + directions[j] * magnitudes[j // g], g = n_channels / len(magnitudes) (a 3-axis force per
 * finger: noise + unit normal x force); times[n] = t. */
static PyObject *
put_group_row(PyObject *self, PyObject *args)
{
    PyObject *rows_obj, *times_obj, *off, *dir, *mag;
    Py_ssize_t n;
    double t;
    if (!PyArg_ParseTuple(args, "OOndO!O!O!:put_group_row", &rows_obj, &times_obj, &n, &t,
                          &PyList_Type, &off, &PyList_Type, &dir, &PyList_Type, &mag))
        return NULL;
    Py_buffer v[2];
    int f32;
    if (get_rows_times(rows_obj, times_obj, v, &f32) < 0) return NULL;
    Py_buffer *rv = &v[0], *tv = &v[1];
    Py_ssize_t nch = rv->shape[1], groups = PyList_GET_SIZE(mag);
    if (f32 || groups < 1 || nch % groups != 0 || PyList_GET_SIZE(off) < nch
        || PyList_GET_SIZE(dir) < nch || n < 0 || n >= rv->shape[0] || n >= tv->shape[0]) {
        PyErr_Format(PyExc_ValueError, "%zd magnitudes, %zd offsets and %zd directions at row "
                     "%zd do not fit float64 rows of shape (%zd, %zd)", groups,
                     PyList_GET_SIZE(off), PyList_GET_SIZE(dir), n, rv->shape[0], nch);
        goto fail;
    }
    Py_ssize_t g = nch / groups;
    double *row = (double *)rv->buf + n * nch;
    for (Py_ssize_t j = 0; j < nch; j++) {
        double o = PyFloat_AsDouble(PyList_GET_ITEM(off, j));
        double d = PyFloat_AsDouble(PyList_GET_ITEM(dir, j));
        double m = PyFloat_AsDouble(PyList_GET_ITEM(mag, j / g));
        if (PyErr_Occurred()) goto fail;
        row[j] = o + d * m;
    }
    ((double *)tv->buf)[n] = t;
    release(v, 2);
    Py_RETURN_NONE;
fail:
    release(v, 2);
    return NULL;
}

/* mix_basis(basis, start, weights, out): out[s, c] = sum over m of basis[start + s, c, m] *
 * weights[m], summed from m = 0 up (the simulated EMG: each muscle's carrier as a channel
 * sees it, times the muscle's drive, plus the additive noise). */
static PyObject *
mix_basis(PyObject *self, PyObject *args)
{
    PyObject *basis_obj, *w_obj, *out_obj;
    Py_ssize_t start;
    if (!PyArg_ParseTuple(args, "OnOO:mix_basis", &basis_obj, &start, &w_obj, &out_obj))
        return NULL;
    Py_buffer v[3];
    int nv = 0;
    if (get_view(basis_obj, &v[nv], 3, 'd', "basis") < 0) return NULL;
    nv++;
    if (get_view(w_obj, &v[nv], 1, 'd', "weights") < 0) goto fail;
    nv++;
    if (get_view(out_obj, &v[nv], 2, 'd', "out") < 0) goto fail;
    nv++;
    Py_ssize_t n = v[2].shape[0], nch = v[0].shape[1], nm = v[0].shape[2];
    if (v[1].shape[0] != nm || v[2].shape[1] != nch || nm < 1 || start < 0
        || start + n > v[0].shape[0]) {
        PyErr_SetString(PyExc_ValueError, "basis (N, n_channels, n_terms), weights (n_terms,) "
                        "and out (n, n_channels) do not fit");
        goto fail;
    }
    const double *b = (const double *)v[0].buf + start * nch * nm, *w = (const double *)v[1].buf;
    double *out = (double *)v[2].buf;
    for (Py_ssize_t j = 0; j < n * nch; j++) {
        const double *terms = b + j * nm;
        double acc = terms[0] * w[0];
        for (Py_ssize_t m = 1; m < nm; m++) acc = acc + terms[m] * w[m];
        out[j] = acc;
    }
    release(v, nv);
    Py_RETURN_NONE;
fail:
    release(v, nv);
    return NULL;
}

/* synergy_velocities(sigma_input, forces, active_rows, direction_rows, s1, s2, k, gamma, f_c)
 * -> list or None: SynergyVelocityController.step_values (eqs. 5-6 of paper 002): the dead-
 * zoned closure level times each active finger's contact gain, times the finger's block of
 * the synergy direction. None (nothing computed) for what the Python path refuses with its
 * own message: a count of forces other than the active fingers', or a NaN. */
static PyObject *
synergy_velocities(PyObject *self, PyObject *args)
{
    double x, s1, s2, k, g, fc;
    PyObject *forces, *active, *dirs;
    if (!PyArg_ParseTuple(args, "dO!O!O!ddddd:synergy_velocities", &x, &PyList_Type, &forces,
                          &PyTuple_Type, &active, &PyList_Type, &dirs, &s1, &s2, &k, &g, &fc))
        return NULL;
    Py_ssize_t n_active = PyTuple_GET_SIZE(active), n_fingers = PyList_GET_SIZE(dirs);
    if (PyList_GET_SIZE(forces) != n_active || isnan(x) || n_fingers > 64) Py_RETURN_NONE;
    double sigma = x <= s1 ? x - s1 : (x >= s2 ? x - s2 : 0.0);
    double rates[64];
    for (Py_ssize_t i = 0; i < n_fingers; i++) rates[i] = 0.0;
    for (Py_ssize_t a = 0; a < n_active; a++) {
        Py_ssize_t row = PyLong_AsSsize_t(PyTuple_GET_ITEM(active, a));
        double f = PyFloat_AsDouble(PyList_GET_ITEM(forces, a));
        if (PyErr_Occurred()) return NULL;
        f = fabs(f);
        if (isnan(f) || row < 0 || row >= n_fingers) Py_RETURN_NONE;
        double gain = f < fc ? k * (((1.0 - g) / g) * f / fc + 1.0) : k / g;
        rates[row] = gain * sigma;
    }
    Py_ssize_t total = 0;
    for (Py_ssize_t i = 0; i < n_fingers; i++) {
        PyObject *r = PyList_GET_ITEM(dirs, i);
        if (!PyList_Check(r)) {
            PyErr_SetString(PyExc_TypeError, "direction_rows must be a list of lists");
            return NULL;
        }
        total += PyList_GET_SIZE(r);
    }
    PyObject *out = PyList_New(total);
    if (out == NULL) return NULL;
    Py_ssize_t j = 0;
    for (Py_ssize_t i = 0; i < n_fingers; i++) {
        PyObject *r = PyList_GET_ITEM(dirs, i);
        for (Py_ssize_t m = 0; m < PyList_GET_SIZE(r); m++) {
            double d = PyFloat_AsDouble(PyList_GET_ITEM(r, m));
            PyObject *v = (d == -1.0 && PyErr_Occurred()) ? NULL : PyFloat_FromDouble(rates[i] * d);
            if (v == NULL) {
                Py_DECREF(out);
                return NULL;
            }
            PyList_SET_ITEM(out, j++, v);
        }
    }
    return out;
}

static PyMethodDef methods[] = {
    {"synergy_velocities", synergy_velocities, METH_VARARGS,
     "synergy_velocities(sigma_input, forces, active_rows, direction_rows, s1, s2, k, gamma, "
     "f_c) -> list or None: the synergy controller's joint velocity references."},
    {"mix_basis", mix_basis, METH_VARARGS,
     "mix_basis(basis, start, weights, out): out = basis[start:start+n] @ weights, summed in "
     "order."},
    {"hand_closure_step", hand_closure_step, METH_VARARGS,
     "hand_closure_step(q, q_ref, q_contact, qdot_ref, dt, q_max, alpha): one servo step."},
    {"put_group_row", put_group_row, METH_VARARGS,
     "put_group_row(rows, times, n, t, offsets, directions, magnitudes): a grouped row."},
    {"clip_floats", clip_floats, METH_VARARGS,
     "clip_floats(values, vmax) -> list: clipped to [-vmax, vmax], non-finite values 0.0."},
    {"means_of_three", means_of_three, METH_VARARGS,
     "means_of_three(values) -> list: the mean of each run of three, kept between them."},
    {"put_row", put_row, METH_VARARGS,
     "put_row(rows, times, n, t, row): rows[n] = row, times[n] = t."},
    {"put_block", put_block, METH_VARARGS,
     "put_block(rows, times, n, t, block): rows[n:n+k] = block, times[n:n+k] = t."},
    {"chain_inplace", chain_inplace, METH_VARARGS,
     "chain_inplace(x, program): run the block x (n_samples, n_channels) through the\n"
     "chain's stages in place, updating each stage's state arrays."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_kernels",
    "Compiled kernels of the control tick (see models/_kernels.c).", -1, methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC
PyInit__kernels(void)
{
    return PyModule_Create(&module);
}
