/*
 * optimize.fmu._design_calls: the optimiser's seven FMI 2.0 calls for one design, made from C.
 *
 * FMUDriver.peak (optimize/fmu/driver.py) evaluates a design with fmi2Reset, fmi2SetReal,
 * fmi2SetupExperiment, fmi2EnterInitializationMode, fmi2ExitInitializationMode, fmi2DoStep and
 * fmi2GetReal. Made one by one from Python, every call goes through ctypes (about 0.35 us each,
 * argument objects, the status back as a Python int) and the driver's own Python between them.
 * Here one Python call makes the seven in a row, as a C master would, on the same value-reference
 * and value arrays the driver made (ctypes arrays, held through the buffer protocol), and stops at
 * the first status worse than fmi2Warning. It does exactly what the Python path does, call for
 * call, so the FMU cannot tell the two apart; the driver keeps that path where this module was not
 * built (no C compiler at install) and for the FMI 3.0 twin.
 *
 * Called with the GIL held, as the driver's ctypes.PyDLL calls are: the FMU's own binary and
 * pythonfmu's take it re-entrantly with PyGILState_Ensure.
 *
 * DesignCalls(entry_points, component, set_references, set_values, fixed, get_references,
 *             get_values, messages, owner)
 *   entry_points    the seven functions' addresses, in the order above
 *   component       the fmi2Component's address
 *   set_references  fmi2ValueReference[n] and fmi2Real[n]: the fixed Reals first (``fixed`` of
 *   set_values      them, already filled in), then room for the design and the start speed
 *   get_references  fmi2ValueReference[m] and fmi2Real[m]: the outputs read after the step
 *   get_values
 *   messages        the driver's list of logged messages: not empty after initialisation means
 *                   pythonfmu's stock binary refused it by logging (the driver says so, not a step)
 *   owner           kept alive with this object (the library that holds the entry points)
 *
 * evaluate(design, omega, reset, step_size) -> list of m floats, or
 *   (k, status)     call k (0..6, the order above) returned status (> fmi2Warning), or an int:
 *   INITIALISED_WITH_MESSAGES   stopped after fmi2ExitInitializationMode, messages were logged
 *   NOT_FINITE      the outputs were read but one is not finite (they are in get_values)
 * ``design`` is a float64 vector (copied as it is) or any sequence of numbers (converted as
 * float() does, as ctypes does); ``omega`` None or the start speed set after it; ``reset`` false
 * skips fmi2Reset (a fresh instance).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <string.h>

typedef void *Component;
typedef unsigned int ValueReference;
typedef int Status; /* fmi2Status */
typedef Status Call0(Component);
typedef Status SetReal(Component, const ValueReference[], size_t, const double[]);
typedef Status GetReal(Component, const ValueReference[], size_t, double[]);
typedef Status SetupExperiment(Component, int, double, double, int, double);
typedef Status DoStep(Component, double, double, int);

#define WARNING 1
#define INITIALISED_WITH_MESSAGES 100
#define NOT_FINITE 101
#define N_CALLS 7

typedef struct {
    PyObject_HEAD
    Call0 *reset, *enter, *exit;
    SetReal *set_real;
    SetupExperiment *setup;
    DoStep *do_step;
    GetReal *get_real;
    Component component;
    Py_buffer views[4]; /* set_references, set_values, get_references, get_values */
    int n_views;
    Py_ssize_t fixed, capacity, outputs;
    PyObject *messages, *owner;
} DesignCalls;

static void DesignCalls_dealloc(PyObject *self)
{
    DesignCalls *d = (DesignCalls *)self;
    for (int k = 0; k < d->n_views; ++k) PyBuffer_Release(&d->views[k]);
    d->n_views = 0;
    Py_CLEAR(d->messages);
    Py_CLEAR(d->owner);
    PyTypeObject *type = Py_TYPE(self);
    freefunc free_self = (freefunc)PyType_GetSlot(type, Py_tp_free);
    free_self(self);
    Py_DECREF(type);
}

static void *address_of(PyObject *value, const char *what)
{
    void *address = PyLong_AsVoidPtr(value);
    if (!address && !PyErr_Occurred()) PyErr_Format(PyExc_ValueError, "%s is a NULL address", what);
    return address;
}

/* A writable, contiguous array of `count` items of `size` bytes (a ctypes array), held in view k. */
static int hold(DesignCalls *d, PyObject *array, Py_ssize_t size, const char *what)
{
    Py_buffer *view = &d->views[d->n_views];
    if (PyObject_GetBuffer(array, view, PyBUF_WRITABLE | PyBUF_ND) < 0) return -1;
    ++d->n_views;
    if (view->itemsize != size || view->len % size) {
        PyErr_Format(PyExc_ValueError, "%s must be an array of %zd-byte items", what, size);
        return -1;
    }
    return 0;
}

static int DesignCalls_init(PyObject *self, PyObject *args, PyObject *kwargs)
{
    DesignCalls *d = (DesignCalls *)self;
    PyObject *entry_points, *component, *set_references, *set_values, *get_references, *get_values, *messages, *owner;
    Py_ssize_t fixed;
    static char *keywords[] = {"entry_points", "component", "set_references", "set_values", "fixed",
                               "get_references", "get_values", "messages", "owner", NULL};
    if (d->n_views) {
        PyErr_SetString(PyExc_RuntimeError, "DesignCalls is initialised once");
        return -1;
    }
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOOOnOOOO", keywords, &entry_points, &component,
                                     &set_references, &set_values, &fixed, &get_references, &get_values, &messages,
                                     &owner))
        return -1;
    if (!PyList_Check(messages)) {
        PyErr_SetString(PyExc_TypeError, "messages must be a list");
        return -1;
    }
    PyObject *addresses = PySequence_Tuple(entry_points);
    if (!addresses) return -1;
    if (PyTuple_Size(addresses) != N_CALLS) {
        Py_DECREF(addresses);
        PyErr_Format(PyExc_ValueError, "entry_points must be %d addresses", N_CALLS);
        return -1;
    }
    void *f[N_CALLS];
    for (int k = 0; k < N_CALLS; ++k)
        if (!(f[k] = address_of(PyTuple_GetItem(addresses, k), "an entry point"))) {
            Py_DECREF(addresses);
            return -1;
        }
    Py_DECREF(addresses);
    d->reset = (Call0 *)f[0];
    d->set_real = (SetReal *)f[1];
    d->setup = (SetupExperiment *)f[2];
    d->enter = (Call0 *)f[3];
    d->exit = (Call0 *)f[4];
    d->do_step = (DoStep *)f[5];
    d->get_real = (GetReal *)f[6];
    if (!(d->component = address_of(component, "component"))) return -1;
    if (hold(d, set_references, sizeof(ValueReference), "set_references") < 0 ||
        hold(d, set_values, sizeof(double), "set_values") < 0 ||
        hold(d, get_references, sizeof(ValueReference), "get_references") < 0 ||
        hold(d, get_values, sizeof(double), "get_values") < 0)
        return -1;
    d->capacity = d->views[1].len / (Py_ssize_t)sizeof(double);
    d->outputs = d->views[3].len / (Py_ssize_t)sizeof(double);
    if (d->views[0].len / (Py_ssize_t)sizeof(ValueReference) != d->capacity ||
        d->views[2].len / (Py_ssize_t)sizeof(ValueReference) != d->outputs || d->outputs < 1) {
        PyErr_SetString(PyExc_ValueError, "each value array must match its value references (and outputs >= 1)");
        return -1;
    }
    if (fixed < 0 || fixed > d->capacity) {
        PyErr_Format(PyExc_ValueError, "fixed must be 0 to %zd", d->capacity);
        return -1;
    }
    d->fixed = fixed;
    Py_INCREF(messages);
    d->messages = messages;
    Py_INCREF(owner);
    d->owner = owner;
    return 0;
}

static Py_ssize_t too_long(Py_ssize_t n, Py_ssize_t room)
{
    PyErr_Format(PyExc_ValueError, "the design has %zd values; this driver sets at most %zd", n, room);
    return -1;
}

/* The design into set_values after the fixed Reals; the number of values written, or -1. */
static Py_ssize_t copy_design(DesignCalls *d, PyObject *design, Py_ssize_t room)
{
    double *target = (double *)d->views[1].buf + d->fixed;
    Py_buffer b;
    if (PyObject_GetBuffer(design, &b, PyBUF_FORMAT | PyBUF_C_CONTIGUOUS) == 0) {
        int ok = b.ndim == 1 && b.itemsize == (Py_ssize_t)sizeof(double) && b.format && strcmp(b.format, "d") == 0;
        Py_ssize_t n = b.len / (Py_ssize_t)sizeof(double);
        if (ok && n <= room) memcpy(target, b.buf, (size_t)n * sizeof(double));
        PyBuffer_Release(&b);
        if (ok) return n <= room ? n : too_long(n, room);
    } else {
        PyErr_Clear(); /* not a buffer: a sequence of numbers */
    }
    Py_ssize_t n = PySequence_Size(design);
    if (n < 0) return -1;
    if (n > room) return too_long(n, room);
    for (Py_ssize_t k = 0; k < n; ++k) {
        PyObject *item = PySequence_GetItem(design, k);
        double value = item ? PyFloat_AsDouble(item) : -1.0;
        Py_XDECREF(item);
        if (value == -1.0 && PyErr_Occurred()) return -1;
        target[k] = value;
    }
    return n;
}

#define CALL(k, expression)                                                                         \
    do {                                                                                            \
        Status s = (expression);                                                                    \
        if (PyErr_Occurred()) return NULL; /* as ctypes.PyDLL does after a call */                   \
        if (s > WARNING) return Py_BuildValue("(ii)", (k), (int)s);                                 \
    } while (0)

static PyObject *DesignCalls_evaluate(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    DesignCalls *d = (DesignCalls *)self;
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "evaluate(design, omega, reset, step_size)");
        return NULL;
    }
    int omega_given = args[1] != Py_None;
    Py_ssize_t n = copy_design(d, args[0], d->capacity - d->fixed - omega_given);
    if (n < 0) return NULL;
    Py_ssize_t count = d->fixed + n;
    if (omega_given) {
        double omega = PyFloat_AsDouble(args[1]);
        if (omega == -1.0 && PyErr_Occurred()) return NULL;
        ((double *)d->views[1].buf)[count++] = omega;
    }
    int reset = PyObject_IsTrue(args[2]);
    if (reset < 0) return NULL;
    double step = PyFloat_AsDouble(args[3]);
    if (step == -1.0 && PyErr_Occurred()) return NULL;

    Component c = d->component;
    double *out = d->views[3].buf;
    if (reset) CALL(0, d->reset(c));
    if (count) CALL(1, d->set_real(c, d->views[0].buf, (size_t)count, d->views[1].buf));
    CALL(2, d->setup(c, 0, 0.0, 0.0, 0, 0.0));
    CALL(3, d->enter(c));
    CALL(4, d->exit(c));
    Py_ssize_t logged = PyList_Size(d->messages);
    if (logged < 0) return NULL;
    if (logged) return PyLong_FromLong(INITIALISED_WITH_MESSAGES);
    CALL(5, d->do_step(c, 0.0, step, 1));
    CALL(6, d->get_real(c, d->views[2].buf, (size_t)d->outputs, out));
    for (Py_ssize_t k = 0; k < d->outputs; ++k)
        if (!isfinite(out[k])) return PyLong_FromLong(NOT_FINITE);
    PyObject *values = PyList_New(d->outputs);
    for (Py_ssize_t k = 0; values && k < d->outputs; ++k) {
        PyObject *value = PyFloat_FromDouble(out[k]);
        if (!value || PyList_SetItem(values, k, value) < 0) Py_CLEAR(values);
    }
    return values;
}

static PyMethodDef DesignCalls_methods[] = {
    {"evaluate", (PyCFunction)(void (*)(void))DesignCalls_evaluate, METH_FASTCALL,
     "evaluate(design, omega, reset, step_size) -> the outputs (list), (call, status) or a code (module docstring)"},
    {NULL, NULL, 0, NULL},
};

static PyType_Slot DesignCalls_slots[] = {
    {Py_tp_doc, "DesignCalls(entry_points, component, set_references, set_values, fixed, get_references, "
                "get_values, messages, owner): one design's seven FMI calls from C"},
    {Py_tp_init, DesignCalls_init},
    {Py_tp_dealloc, DesignCalls_dealloc},
    {Py_tp_methods, DesignCalls_methods},
    {Py_tp_new, PyType_GenericNew},
    {0, NULL},
};

static PyType_Spec DesignCalls_spec = {"_design_calls.DesignCalls", sizeof(DesignCalls), 0, Py_TPFLAGS_DEFAULT,
                                       DesignCalls_slots};

static int module_exec(PyObject *module)
{
    PyObject *type = PyType_FromSpec(&DesignCalls_spec);
    if (!type) return -1;
    if (PyModule_AddObject(module, "DesignCalls", type) < 0) {
        Py_DECREF(type);
        return -1;
    }
    if (PyModule_AddIntConstant(module, "INITIALISED_WITH_MESSAGES", INITIALISED_WITH_MESSAGES) < 0) return -1;
    return PyModule_AddIntConstant(module, "NOT_FINITE", NOT_FINITE);
}

static PyModuleDef_Slot module_slots[] = {{Py_mod_exec, module_exec}, {0, NULL}};

static struct PyModuleDef module_definition = {
    PyModuleDef_HEAD_INIT, "_design_calls",
    "One design's seven FMI 2.0 calls from C (optimize/fmu/c_host/design_calls.c)", 0, NULL, module_slots,
    NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__design_calls(void) { return PyModuleDef_Init(&module_definition); }
