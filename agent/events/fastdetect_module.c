/*
 * Python interface of the event detector's compiled core (fastdetect.c), used by
 * agent/events/fast.py.
 */
#include <Python.h>
#include <stdint.h>
#include <string.h>

#include "fastdetect.h"

/* ---- Python interface (buffer protocol: no per-array conversion cost) ---------------- */

static void capsule_free(PyObject *cap) {
    wl_free((wl_state *)PyCapsule_GetPointer(cap, "wl_state"));
}

static wl_state *get_state(PyObject *cap) {
    return (wl_state *)PyCapsule_GetPointer(cap, "wl_state");
}

/* new(params: seam.pack(DetectorParams)) -> state */
static PyObject *py_new(PyObject *self, PyObject *args) {
    Py_buffer pb;
    if (!PyArg_ParseTuple(args, "y*", &pb)) return NULL;
    if (pb.len != (Py_ssize_t)sizeof(detector_params)) {
        PyBuffer_Release(&pb);
        PyErr_SetString(PyExc_ValueError, "expected a packed DetectorParams");
        return NULL;
    }
    wl_state *s = wl_new((const detector_params *)pb.buf);
    PyBuffer_Release(&pb);
    if (!s) return PyErr_NoMemory();
    return PyCapsule_New(s, "wl_state", capsule_free);
}

/* update(state, t, shaft, dir, lift, tilt, pls, fr, keep, out[3*cap], steady[cap],
          ev_f[4*ecap], ev_i[3*ecap]) -> (kept, n_events, wm_l, wm_d, copied, fuel)
   ev_f rows: t dist fuel enter; ev_i rows: code optional sign
   out rows: t lift pls, written only if copied (else the kept samples are the inputs);
   fuel: the cumulative fuel (l) at the last kept sample */
static PyObject *py_update(PyObject *self, PyObject *args) {
    PyObject *cap;
    Py_buffer b[12];
    if (!PyArg_ParseTuple(args, "Oy*y*y*y*y*y*y*w*w*w*w*w*", &cap, &b[0], &b[1], &b[2], &b[3],
                          &b[4], &b[5], &b[6], &b[7], &b[8], &b[9], &b[10], &b[11]))
        return NULL;
    PyObject *ret = NULL;
    wl_state *s = get_state(cap);
    int64_t n = b[0].len / (Py_ssize_t)sizeof(double);
    int64_t ocap = b[8].len / (Py_ssize_t)(3 * sizeof(double));
    int64_t ecap = b[10].len / (Py_ssize_t)(4 * sizeof(double));
    int ok = s != NULL && b[7].len >= n && ocap >= n && b[9].len >= n &&
             b[11].len >= 3 * ecap && ecap >= 8 * n;
    for (int i = 1; i < 7; i++) ok = ok && b[i].len / (Py_ssize_t)sizeof(double) == n;
    if (!ok) {
        if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "bad buffer sizes");
        goto done;
    }
    double *o = (double *)b[8].buf;
    double *evf = (double *)b[10].buf;
    int8_t *evi = (int8_t *)b[11].buf;
    int64_t nev = 0;
    double wm[2] = {0, 0};
    int copied = 0;
    int64_t m;
    Py_BEGIN_ALLOW_THREADS
    m = wl_update(s, n, b[0].buf, b[1].buf, b[2].buf, b[3].buf, b[4].buf, b[5].buf, b[6].buf,
                  (uint8_t *)b[7].buf, o, o + ocap, o + 2 * ocap, (uint8_t *)b[9].buf, &copied,
                  evf, evi, (uint8_t *)(evi + ecap), evf + ecap, evf + 2 * ecap,
                  evf + 3 * ecap, evi + 2 * ecap, ecap, &nev, wm);
    Py_END_ALLOW_THREADS
    if (m < 0) { PyErr_NoMemory(); goto done; }
    ret = Py_BuildValue("LLddid", (long long)m, (long long)nev, wm[0], wm[1], copied, s->fuel);
done:
    for (int i = 0; i < 12; i++) PyBuffer_Release(&b[i]);
    return ret;
}

static PyObject *py_flush(PyObject *self, PyObject *args) {
    PyObject *cap;
    if (!PyArg_ParseTuple(args, "O", &cap)) return NULL;
    wl_state *s = get_state(cap);
    if (!s) return NULL;
    double t, d, f;
    if (wl_flush(s, &t, &d, &f)) return Py_BuildValue("(ddd)", t, d, f);
    Py_RETURN_NONE;
}

static PyObject *py_snapshot(PyObject *self, PyObject *args) {
    PyObject *cap;
    if (!PyArg_ParseTuple(args, "O", &cap)) return NULL;
    wl_state *s = get_state(cap);
    if (!s) return NULL;
    PyObject *out = PyBytes_FromStringAndSize(NULL, wl_snapshot_size(s));
    if (!out) return NULL;
    wl_snapshot(s, PyBytes_AS_STRING(out));
    return out;
}

static PyObject *py_restore(PyObject *self, PyObject *args) {
    Py_buffer pb;
    if (!PyArg_ParseTuple(args, "y*", &pb)) return NULL;
    if (pb.len < (Py_ssize_t)sizeof(wl_state) ||
        pb.len != wl_snapshot_size((const wl_state *)pb.buf)) {
        PyBuffer_Release(&pb);
        PyErr_SetString(PyExc_ValueError, "not a detector snapshot");
        return NULL;
    }
    wl_state *s = wl_restore((const char *)pb.buf);
    PyBuffer_Release(&pb);
    if (!s) return PyErr_NoMemory();
    return PyCapsule_New(s, "wl_state", capsule_free);
}

static PyMethodDef methods[] = {
    {"new", py_new, METH_VARARGS, "new(params) -> state"},
    {"update", py_update, METH_VARARGS, "update(state, 7 inputs, keep, out, steady, ev_f, ev_i)"},
    {"flush", py_flush, METH_VARARGS, "flush(state) -> (t, dist, fuel) or None"},
    {"snapshot", py_snapshot, METH_VARARGS, "snapshot(state) -> bytes"},
    {"restore", py_restore, METH_VARARGS, "restore(bytes) -> state"},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef moddef = {PyModuleDef_HEAD_INIT, "_fastdetect",
                                    "Compiled core of the event detector", -1, methods};
PyMODINIT_FUNC PyInit__fastdetect(void) {
    PyObject *m = PyModule_Create(&moddef);
    if (m && seam_export(m) < 0) Py_CLEAR(m);
    return m;
}
