/*
 * <id>_bridge.so (EngineMount_bridge.so): runs the FMU's Python model for the FMI 2.0 calls that
 * the loader (loader.c) forwards, once an interpreter runs in the process. Nothing here is
 * specific to EngineMount: any pythonfmu slave runs through it. Its Python half is
 * resources/fmu_bridge_helpers.py (fmu_src/native/fmu_bridge_helpers.py).
 *
 * The Python side is pythonfmu's contract, so that the same model also runs under pythonfmu's
 * stock binary (win64, or a build without a C compiler):
 *   resources/slavemodule.txt    the module to import (resources/ goes on sys.path); its deepest
 *                                subclass of pythonfmu's Fmi2Slave is the model class
 *   Model(instance_name=, resources=, visible=, fmi2_status_codes=True)
 *                                one object per instance, a new one at every fmi2Reset unless the
 *                                model has _fmi2_reset() (below)
 *   set_real/_integer/_boolean/_string(vrs, values), get_*(vrs) -> list,
 *   setup_experiment(start, stop, tolerance), enter_initialization_mode(),
 *   exit_initialization_mode(), do_step(t, h), terminate(), _get_fmu_state(),
 *   _set_fmu_state(state), _fmu_state_to_bytes(state), _fmu_state_from_bytes(data),
 *   _get_log_queue() -> the list of records (.status, .category, .msg) drained after each call.
 *   _fmi2_reset()                optional, this bridge's own: fmi2Reset in place, the object and its
 *                                log queue kept (pythonfmu's binary makes a new object instead)
 *
 * Status codes. A method's result None or True is fmi2OK, False fmi2Discard, an integer
 * (pythonfmu's Fmi2Status) that status. A Python exception is fmi2Error, logged with its text and
 * traceback; the instance survives (fmi2Reset makes a new model object, or resets it in place).
 * fmi2_status_codes=True tells the model so: pythonfmu's stock binary honours do_step's truth only
 * and makes exceptions fmi2Fatal. After a call that changes the model (set, set-up,
 * initialisation, step) returned fmi2Error, only fmi2Reset, fmi2SetFMUstate, getters, state
 * functions, fmi2Terminate and fmi2FreeInstance are accepted (FMI 2.0, 4.2.4); the rest answer
 * fmi2Error and say why.
 *
 * In a host that cannot take fmi2Error during initialisation (libcosim; the loader decides, see
 * loader.c) an error before the first fmi2DoStep is logged when it happens and returned by that
 * first fmi2DoStep instead.
 *
 * Log records with status fmi2Warning or worse always reach the master's logger: they explain a
 * status it receives. fmi2OK records follow loggingOn and fmi2SetDebugLogging's categories.
 *
 * KeyboardInterrupt raised in the model (Ctrl-C in a Python host, whose main thread runs the
 * model) ends the call with fmi2Error and is re-armed with PyErr_SetInterrupt, so the host's own
 * code still sees the Ctrl-C.
 *
 * Every call takes the GIL with PyGILState_Ensure: FMI allows calls from any thread, and Python
 * hosts using ctypes release the GIL around them.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2FunctionTypes.h"
#include "fmu_bridge.h"

#define EXPORT __attribute__((visibility("default")))
#define INSTANCE_MAGIC 0x454d4931u /* "EMI1" */
#define STATE_MAGIC 0x454d5331u    /* "EMS1" */
#define MESSAGE_SIZE 4096
#define HELPERS_FILE "fmu_bridge_helpers.py" /* in resources/: fmu_src/native/fmu_bridge_helpers.py */

/* -- per process (per copy of this library): interned names, the helpers, the model class ------- */
enum {
    SET_REAL, SET_INTEGER, SET_BOOLEAN, SET_STRING, GET_REAL, GET_INTEGER, GET_BOOLEAN, GET_STRING,
    SETUP_EXPERIMENT, ENTER_INITIALIZATION_MODE, EXIT_INITIALIZATION_MODE, DO_STEP, TERMINATE,
    GET_FMU_STATE, SET_FMU_STATE, FMU_STATE_TO_BYTES, FMU_STATE_FROM_BYTES, GET_LOG_QUEUE, FMI2_RESET,
    RECORD_STATUS, RECORD_CATEGORY, RECORD_MESSAGE, N_NAMES
};
static const char *const NAME_TEXT[N_NAMES] = {
    "set_real", "set_integer", "set_boolean", "set_string", "get_real", "get_integer", "get_boolean",
    "get_string", "setup_experiment", "enter_initialization_mode", "exit_initialization_mode", "do_step",
    "terminate", "_get_fmu_state", "_set_fmu_state", "_fmu_state_to_bytes", "_fmu_state_from_bytes",
    "_get_log_queue", "_fmi2_reset", "status", "category", "msg"};
static PyObject *names[N_NAMES];
static PyObject *helper_load, *helper_describe, *empty_tuple;
static PyObject *model_class;
static int enter_is_inherited; /* the model keeps Fmi2Slave's enter_initialization_mode, which does nothing */
static char **known_categories; /* the model's log categories (modelDescription.xml LogCategories) */
static size_t n_known_categories;

/* -- an instance ----------------------------------------------------------------------------------- */
typedef struct {
    unsigned magic;
    char *name;
    fmi2CallbackFunctions callbacks;
    PyObject *kwargs;    /* for the model class: the same at every fmi2Reset */
    PyObject *model;     /* NULL if creating it failed */
    PyObject *log_queue; /* the model's list of log records */
    int resets_in_place; /* the model has _fmi2_reset(): fmi2Reset keeps the object */
    int logging_on;
    char **debug_categories; /* fmi2SetDebugLogging's list; none: all */
    size_t n_debug_categories;
    int failed; /* FMI's error state: a call that changes the model returned fmi2Error */
    char failed_call[48];
    int defer_initialization_errors; /* see the top of this file */
    int stepped;                     /* fmi2DoStep was called since instantiation or reset */
    char deferred_call[48];          /* the call whose fmi2Error the first fmi2DoStep returns */
    char *deferred_message;          /* and the first error it logged */
    char *last_error;                /* the text of the last fmi2Error or fmi2Fatal record */
    double last_successful_time;
    char **strings; /* what fmi2GetString returned last (valid until the next call) */
    size_t n_strings;
} Instance;

typedef struct {
    unsigned magic;
    PyObject *state; /* what the model's _get_fmu_state returned */
    PyObject *bytes; /* its serialisation, once asked for */
} SavedState;

static int debug_enabled(Instance *in, const char *category)
{
    if (!in->logging_on) return 0;
    if (!in->n_debug_categories) return 1;
    for (size_t k = 0; k < in->n_debug_categories; ++k)
        if (!strcmp(in->debug_categories[k], "logAll") || (category && !strcmp(in->debug_categories[k], category)))
            return 1;
    return 0;
}

static const char *default_category(fmi2Status status)
{
    switch (status) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

static void deliver(Instance *in, fmi2Status status, const char *category, const char *text)
{
    if (!in->callbacks.logger) return;
    if (!category || !*category) category = default_category(status);
    if (status == fmi2OK && !debug_enabled(in, category)) return;
    if (status >= fmi2Error) {
        free(in->last_error);
        in->last_error = strdup(text);
    }
    char *escaped = escape_message(text);
    in->callbacks.logger(in->callbacks.componentEnvironment, in->name, status, category,
                         escaped ? escaped : "(out of memory)");
    free(escaped);
}

static void log_text(Instance *in, fmi2Status status, const char *format, ...)
{
    char message[MESSAGE_SIZE];
    va_list args;
    va_start(args, format);
    vsnprintf(message, sizeof message, format, args);
    va_end(args);
    deliver(in, status, NULL, message);
}

/* The pending exception, normalised, with its traceback (new reference), the error indicator cleared. */
static PyObject *take_exception(void)
{
#if PY_VERSION_HEX >= 0x030C0000
    return PyErr_GetRaisedException();
#else
    PyObject *type, *value, *traceback;
    PyErr_Fetch(&type, &value, &traceback);
    if (!type) return NULL;
    PyErr_NormalizeException(&type, &value, &traceback);
    if (value && traceback) PyException_SetTraceback(value, traceback);
    Py_XDECREF(type);
    Py_XDECREF(traceback);
    return value;
#endif
}

/* Logs "<call> failed: <exception and traceback>" as fmi2Error (steals `error`); re-arms a
 * KeyboardInterrupt after logging, so that the host's interpreter still sees the Ctrl-C. */
static fmi2Status report_error(Instance *in, const char *fmi_call, PyObject *error)
{
    int interrupted = error && PyErr_GivenExceptionMatches(error, PyExc_KeyboardInterrupt);
    PyObject *text = NULL;
    if (error && helper_describe) text = PyObject_CallOneArg(helper_describe, error);
    if (!text && error) {
        PyErr_Clear();
        text = PyObject_Str(error);
    }
    const char *utf8 = text ? PyUnicode_AsUTF8(text) : NULL;
    PyErr_Clear();
    if (interrupted)
        log_text(in, fmi2Error, "%s was interrupted (KeyboardInterrupt); the instance must be reset "
                 "(fmi2Reset) before it is used again", fmi_call);
    else
        log_text(in, fmi2Error, "%s failed: %s", fmi_call, utf8 ? utf8 : "unknown Python error");
    Py_XDECREF(text);
    Py_XDECREF(error);
    if (interrupted) PyErr_SetInterrupt();
    return fmi2Error;
}

static fmi2Status report_exception(Instance *in, const char *fmi_call)
{
    return report_error(in, fmi_call, take_exception());
}

/* Delivers the model's queued log records, oldest first, and empties the queue. */
static void drain_log(Instance *in)
{
    PyObject *queue = in->log_queue;
    if (!queue || PyList_GET_SIZE(queue) == 0) return;
    PyObject *records = PyList_GetSlice(queue, 0, PyList_GET_SIZE(queue));
    if (!records || PyList_SetSlice(queue, 0, PyList_GET_SIZE(records), NULL) < 0) {
        PyErr_Clear();
        Py_XDECREF(records);
        return;
    }
    for (Py_ssize_t k = 0; k < PyList_GET_SIZE(records); ++k) {
        PyObject *record = PyList_GET_ITEM(records, k);
        PyObject *status = PyObject_GetAttr(record, names[RECORD_STATUS]);
        PyObject *category = PyObject_GetAttr(record, names[RECORD_CATEGORY]);
        PyObject *message = PyObject_GetAttr(record, names[RECORD_MESSAGE]);
        PyObject *text = message ? PyObject_Str(message) : NULL;
        long level = status ? PyLong_AsLong(status) : -1;
        const char *category_text = category && PyUnicode_Check(category) ? PyUnicode_AsUTF8(category) : NULL;
        const char *message_text = text ? PyUnicode_AsUTF8(text) : NULL;
        PyErr_Clear();
        if (level < fmi2OK || level > fmi2Fatal) level = fmi2Error;
        deliver(in, (fmi2Status)level, category_text, message_text ? message_text : "(unreadable log record)");
        Py_XDECREF(status);
        Py_XDECREF(category);
        Py_XDECREF(message);
        Py_XDECREF(text);
    }
    Py_DECREF(records);
}

/* The FMI status a model method's result stands for (see the top of this file). */
static fmi2Status status_of(Instance *in, const char *fmi_call, PyObject *result)
{
    if (result == Py_None || result == Py_True) return fmi2OK;
    if (result == Py_False) return fmi2Discard;
    if (PyLong_Check(result)) {
        long value = PyLong_AsLong(result);
        if (value >= fmi2OK && value <= fmi2Fatal) return (fmi2Status)value;
        PyErr_Clear();
        log_text(in, fmi2Error, "%s: the model returned %ld, which is no FMI 2.0 status", fmi_call, value);
        return fmi2Error;
    }
    int truth = PyObject_IsTrue(result);
    if (truth < 0) return report_exception(in, fmi_call);
    return truth ? fmi2OK : fmi2Discard;
}

/* After a model method raised: the model's own log records first, then the exception. */
static fmi2Status method_failed(Instance *in, const char *fmi_call)
{
    PyObject *error = take_exception();
    drain_log(in);
    return report_error(in, fmi_call, error);
}

static void enter_error_state(Instance *in, const char *fmi_call)
{
    if (in->failed) return;
    in->failed = 1;
    snprintf(in->failed_call, sizeof in->failed_call, "%s", fmi_call);
}

/* model.<method>(*args): the status (result or exception), with the model's log delivered first. */
static fmi2Status call_status(Instance *in, const char *fmi_call, int method, PyObject *const *args, size_t n,
                              int changes_model)
{
    PyObject *stack[4] = {in->model};
    for (size_t k = 0; k < n; ++k) stack[k + 1] = args[k];
    PyObject *result = PyObject_VectorcallMethod(names[method], stack, n + 1, NULL);
    fmi2Status status;
    if (result) {
        drain_log(in);
        status = status_of(in, fmi_call, result);
        Py_DECREF(result);
    } else {
        status = method_failed(in, fmi_call);
    }
    if (changes_model && status == fmi2Error) {
        if (in->defer_initialization_errors && !in->stepped && method != DO_STEP) {
            if (!in->deferred_call[0]) {
                snprintf(in->deferred_call, sizeof in->deferred_call, "%s", fmi_call);
                in->deferred_message = in->last_error ? strdup(in->last_error) : NULL;
            }
            return fmi2OK; /* logged now, returned by the first fmi2DoStep */
        }
        enter_error_state(in, fmi_call);
    }
    return status;
}

/* -- checks at the start of every call ---------------------------------------------------------------- */
static Instance *instance_of(fmi2Component c)
{
    Instance *in = (Instance *)c;
    return in && in->magic == INSTANCE_MAGIC ? in : NULL;
}

/* False once a Python host's interpreter has shut down (or is shutting down in another thread). */
static int python_alive(void)
{
#if PY_VERSION_HEX >= 0x030D0000
    int finalizing = Py_IsFinalizing();
#else
    int finalizing = _Py_IsFinalizing();
#endif
    return Py_IsInitialized() && (!finalizing || PyGILState_Check());
}

static int python_usable(Instance *in, const char *fmi_call)
{
    if (python_alive()) return 1;
    log_text(in, fmi2Fatal, "%s: the Python interpreter of this process has shut down", fmi_call);
    return 0;
}

static int model_usable(Instance *in, const char *fmi_call, int in_error_state_too)
{
    if (!in->model) {
        log_text(in, fmi2Error, "%s: there is no model object (creating it failed, see the earlier message); call "
                 "fmi2Reset or fmi2FreeInstance", fmi_call);
        return 0;
    }
    if (in->failed && !in_error_state_too) {
        log_text(in, fmi2Error, "%s is not allowed after %s returned fmi2Error: call fmi2Reset (or fmi2SetFMUstate "
                 "with a state saved before)", fmi_call, in->failed_call);
        return 0;
    }
    return 1;
}

#define BEGIN(fmi_call, in_error_state_too)                                                         \
    Instance *in = instance_of(c);                                                                  \
    if (!in) return fmi2Error;                                                                      \
    if (!python_usable(in, fmi_call)) return fmi2Fatal;                                             \
    PyGILState_STATE gil = PyGILState_Ensure();                                                     \
    fmi2Status status = fmi2Error;                                                                  \
    if (!model_usable(in, fmi_call, in_error_state_too)) goto done;

#define END                                                                                         \
    done:                                                                                           \
    PyGILState_Release(gil);                                                                        \
    return status;

/* Runs resources/fmu_bridge_helpers.py in a namespace of its own (new reference; NULL: logged).
 * Run, not imported: each copy of this library keeps its own helpers, whatever else the process
 * has imported or another FMU has shipped under the same name. */
static PyObject *run_helpers(const char *resources, Instance *in)
{
    PyObject *path = PyUnicode_FromFormat("%s/" HELPERS_FILE, resources);
    PyObject *namespace = PyDict_New();
    PyObject *io = PyImport_ImportModule("io");
    PyObject *file = path && io ? PyObject_CallMethod(io, "open_code", "O", path) : NULL;
    PyObject *source = file ? PyObject_CallMethod(file, "read", NULL) : NULL;
    if (file) {
        PyObject *closed = PyObject_CallMethod(file, "close", NULL);
        Py_XDECREF(closed);
    }
    PyObject *code = source ? Py_CompileStringObject(PyBytes_AsString(source), path, Py_file_input, NULL, -1) : NULL;
    PyObject *name = PyUnicode_FromString("fmu_bridge_helpers");
    PyObject *done = NULL;
    if (code && namespace && name && PyDict_SetItemString(namespace, "__builtins__", PyEval_GetBuiltins()) == 0
        && PyDict_SetItemString(namespace, "__name__", name) == 0 && PyDict_SetItemString(namespace, "__file__", path) == 0)
        done = PyEval_EvalCode(code, namespace, namespace);
    Py_XDECREF(name);
    if (!done) {
        report_exception(in, "fmi2Instantiate (resources/" HELPERS_FILE ")");
        Py_CLEAR(namespace);
    }
    Py_XDECREF(done);
    Py_XDECREF(code);
    Py_XDECREF(source);
    Py_XDECREF(file);
    Py_XDECREF(io);
    Py_XDECREF(path);
    return namespace;
}

/* -- first use in this process ---------------------------------------------------------------------- */
static int prepare_process(const FmuBridgeStart *start, Instance *in)
{
    if (!names[0]) {
        for (int k = 0; k < N_NAMES; ++k) {
            names[k] = PyUnicode_InternFromString(NAME_TEXT[k]);
            if (!names[k]) return 0;
        }
        empty_tuple = PyTuple_New(0);
        if (!empty_tuple) return 0;
    }
    if (!helper_load || !helper_describe) { /* again at a later instantiation if it failed */
        PyObject *namespace = run_helpers(start->resources, in);
        if (!namespace) return 0;
        helper_load = PyDict_GetItemString(namespace, "load");
        helper_describe = PyDict_GetItemString(namespace, "describe");
        Py_XINCREF(helper_load);
        Py_XINCREF(helper_describe);
        Py_DECREF(namespace);
        if (!helper_load || !helper_describe) {
            Py_CLEAR(helper_load);
            Py_CLEAR(helper_describe);
            log_text(in, fmi2Error, "fmi2Instantiate: resources/" HELPERS_FILE " defines no load() or describe()");
            return 0;
        }
    }
    if (model_class) return 1;
    PyObject *dirs = PyList_New(0);
    for (const char *const *dir = start->site_dirs; dirs && dir && *dir; ++dir) {
        PyObject *text = PyUnicode_DecodeFSDefault(*dir);
        if (!text || PyList_Append(dirs, text) < 0) Py_CLEAR(dirs);
        Py_XDECREF(text);
    }
    PyObject *result = dirs ? PyObject_CallFunction(helper_load, "sOiss", start->resources, dirs,
                                                    start->started_python, start->model_identifier,
                                                    start->install_hint ? start->install_hint : "")
                            : NULL;
    Py_XDECREF(dirs);
    if (!result) {
        report_exception(in, "fmi2Instantiate");
        return 0;
    }
    PyObject *categories = PyTuple_GetItem(result, 1);
    Py_ssize_t n = categories ? PyTuple_Size(categories) : 0;
    known_categories = calloc(n > 0 ? (size_t)n : 1, sizeof *known_categories);
    for (Py_ssize_t k = 0; known_categories && k < n; ++k) {
        const char *name = PyUnicode_AsUTF8(PyTuple_GET_ITEM(categories, k));
        if (name && (known_categories[n_known_categories] = strdup(name))) ++n_known_categories;
    }
    PyErr_Clear();
    PyObject *inherited = PyTuple_GetItem(result, 2);
    enter_is_inherited = inherited && PyObject_IsTrue(inherited) == 1;
    PyErr_Clear();
    model_class = PyTuple_GetItem(result, 0);
    Py_XINCREF(model_class);
    Py_DECREF(result);
    return model_class != NULL;
}

/* What FMI's error state and the deferred initialisation error hold, cleared (a new or reset model). */
static void clear_run_state(Instance *in)
{
    in->failed = 0;
    in->stepped = 0;
    in->deferred_call[0] = '\0';
    free(in->deferred_message);
    in->deferred_message = NULL;
}

/* A new model object for the instance (fmi2Instantiate, fmi2Reset); the old one is dropped. */
static int create_model(Instance *in, const char *fmi_call)
{
    drain_log(in);
    Py_CLEAR(in->log_queue);
    Py_CLEAR(in->model);
    clear_run_state(in);
    in->model = PyObject_Call(model_class, empty_tuple, in->kwargs);
    if (!in->model) {
        report_exception(in, fmi_call);
        return 0;
    }
    PyObject *stack[1] = {in->model};
    in->log_queue = PyObject_VectorcallMethod(names[GET_LOG_QUEUE], stack, 1, NULL);
    if (!in->log_queue || !PyList_Check(in->log_queue)) {
        if (!in->log_queue) report_exception(in, fmi_call);
        else log_text(in, fmi2Error, "%s: the model's _get_log_queue() is not a list", fmi_call);
        Py_CLEAR(in->log_queue);
        Py_CLEAR(in->model);
        return 0;
    }
    in->resets_in_place = PyObject_HasAttr(in->model, names[FMI2_RESET]);
    drain_log(in);
    return 1;
}

/* fmi2Reset: a model with _fmi2_reset() returns itself to its state after creation in place (no
 * new object, no keyword arguments to parse: the optimiser resets once per design); any other
 * model, or one whose _fmi2_reset raised (logged as a warning), gets a new object. */
static fmi2Status reset_model(Instance *in)
{
    if (in->model && in->resets_in_place) {
        drain_log(in);
        PyObject *stack[1] = {in->model};
        PyObject *result = PyObject_VectorcallMethod(names[FMI2_RESET], stack, 1, NULL);
        if (result) {
            Py_DECREF(result);
            clear_run_state(in);
            drain_log(in);
            return fmi2OK;
        }
        PyObject *error = take_exception();
        PyObject *text = error ? PyObject_Str(error) : NULL;
        const char *utf8 = text ? PyUnicode_AsUTF8(text) : NULL;
        PyErr_Clear();
        log_text(in, fmi2Warning, "fmi2Reset: the model's _fmi2_reset() failed (%s); a new model object is made "
                 "instead", utf8 ? utf8 : "unknown Python error");
        Py_XDECREF(text);
        Py_XDECREF(error);
        return create_model(in, "fmi2Reset") ? fmi2Warning : fmi2Error;
    }
    return create_model(in, "fmi2Reset") ? fmi2OK : fmi2Error;
}

static void free_strings(Instance *in)
{
    for (size_t k = 0; k < in->n_strings; ++k) free(in->strings[k]);
    free(in->strings);
    in->strings = NULL;
    in->n_strings = 0;
}

static void free_debug_categories(Instance *in)
{
    for (size_t k = 0; k < in->n_debug_categories; ++k) free(in->debug_categories[k]);
    free(in->debug_categories);
    in->debug_categories = NULL;
    in->n_debug_categories = 0;
}

static void destroy(Instance *in)
{
    free_strings(in);
    free_debug_categories(in);
    free(in->deferred_message);
    free(in->last_error);
    free(in->name);
    in->magic = 0;
    free(in);
}

static fmi2Component instantiate(const FmuBridgeStart *start, fmi2String instance_name,
                                 const fmi2CallbackFunctions *functions, fmi2Boolean visible, fmi2Boolean logging_on)
{
    Instance *in = calloc(1, sizeof *in);
    if (!in) return NULL;
    in->magic = INSTANCE_MAGIC;
    in->name = strdup(instance_name ? instance_name : "");
    if (functions) in->callbacks = *functions;
    in->logging_on = logging_on != fmi2False;
    in->defer_initialization_errors = start->defer_initialization_errors;
    if (!in->name) {
        destroy(in);
        return NULL;
    }
    PyGILState_STATE gil = PyGILState_Ensure();
    int ok = prepare_process(start, in);
    if (ok) {
        in->kwargs = Py_BuildValue("{s:s,s:s,s:O,s:O}", "instance_name", in->name, "resources", start->resources,
                                   "visible", visible ? Py_True : Py_False, "fmi2_status_codes", Py_True);
        ok = in->kwargs && create_model(in, "fmi2Instantiate");
        if (!in->kwargs) report_exception(in, "fmi2Instantiate");
    }
    if (!ok) {
        Py_CLEAR(in->kwargs);
        PyErr_Clear();
    }
    PyGILState_Release(gil);
    if (!ok) {
        destroy(in);
        return NULL;
    }
    return in;
}

static void free_instance(fmi2Component c)
{
    Instance *in = instance_of(c);
    if (!in) return;
    if (python_alive()) { /* else the objects went with the interpreter: a host's teardown at exit */
        PyGILState_STATE gil = PyGILState_Ensure();
        drain_log(in);
        Py_CLEAR(in->log_queue);
        Py_CLEAR(in->model);
        Py_CLEAR(in->kwargs);
        PyGILState_Release(gil);
    }
    destroy(in);
}

static fmi2Status set_debug_logging(fmi2Component c, fmi2Boolean logging_on, size_t n, const fmi2String categories[])
{
    Instance *in = instance_of(c);
    if (!in) return fmi2Error;
    in->logging_on = logging_on != fmi2False;
    free_debug_categories(in);
    if (n == 0 || !categories) return fmi2OK;
    in->debug_categories = calloc(n, sizeof *in->debug_categories);
    if (!in->debug_categories) return fmi2Error;
    fmi2Status status = fmi2OK;
    for (size_t k = 0; k < n; ++k) {
        const char *name = categories[k] ? categories[k] : "";
        int known = 0;
        for (size_t j = 0; j < n_known_categories; ++j) known |= !strcmp(known_categories[j], name);
        if (!known) {
            log_text(in, fmi2Warning, "fmi2SetDebugLogging: %s is no log category of this FMU (see LogCategories "
                     "in modelDescription.xml); ignored", name);
            status = fmi2Warning;
            continue;
        }
        if ((in->debug_categories[in->n_debug_categories] = strdup(name))) ++in->n_debug_categories;
    }
    return status;
}

static void log_message(fmi2Component c, fmi2Status status, const char *category, const char *message)
{
    Instance *in = instance_of(c);
    if (in) deliver(in, status, category, message);
}

/* -- initialisation, steps -------------------------------------------------------------------------- */
static fmi2Status setup_experiment(fmi2Component c, fmi2Boolean tolerance_defined, fmi2Real tolerance,
                                   fmi2Real start_time, fmi2Boolean stop_time_defined, fmi2Real stop_time)
{
    BEGIN("fmi2SetupExperiment", 0)
    PyObject *args[3] = {PyFloat_FromDouble(start_time),
                         stop_time_defined ? PyFloat_FromDouble(stop_time) : Py_NewRef(Py_None),
                         tolerance_defined ? PyFloat_FromDouble(tolerance) : Py_NewRef(Py_None)};
    if (args[0] && args[1] && args[2]) {
        status = call_status(in, "fmi2SetupExperiment", SETUP_EXPERIMENT, args, 3, 1);
        if (status <= fmi2Warning) in->last_successful_time = start_time;
    } else {
        status = report_exception(in, "fmi2SetupExperiment");
    }
    for (int k = 0; k < 3; ++k) Py_XDECREF(args[k]);
    END
}

static fmi2Status enter_initialization_mode(fmi2Component c)
{
    BEGIN("fmi2EnterInitializationMode", 0)
    /* a call per design evaluation: a method that does nothing is not called */
    status = enter_is_inherited ? fmi2OK
                                : call_status(in, "fmi2EnterInitializationMode", ENTER_INITIALIZATION_MODE, NULL, 0, 1);
    END
}

static fmi2Status exit_initialization_mode(fmi2Component c)
{
    BEGIN("fmi2ExitInitializationMode", 0)
    status = call_status(in, "fmi2ExitInitializationMode", EXIT_INITIALIZATION_MODE, NULL, 0, 1);
    END
}

static fmi2Status do_step(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_set_state_prior)
{
    (void)no_set_state_prior;
    BEGIN("fmi2DoStep", 0)
    in->stepped = 1;
    if (in->deferred_call[0]) {
        log_text(in, fmi2Error, "%s (from %s; this host gets the errors of the initialisation from the first "
                 "fmi2DoStep)", in->deferred_message ? in->deferred_message : "see the message above",
                 in->deferred_call);
        enter_error_state(in, "fmi2DoStep");
        goto done;
    }
    PyObject *args[2] = {PyFloat_FromDouble(t), PyFloat_FromDouble(h)};
    if (args[0] && args[1]) {
        status = call_status(in, "fmi2DoStep", DO_STEP, args, 2, 1);
        if (status <= fmi2Warning) in->last_successful_time = t + h;
    } else {
        status = report_exception(in, "fmi2DoStep");
    }
    Py_XDECREF(args[0]);
    Py_XDECREF(args[1]);
    END
}

static fmi2Status terminate(fmi2Component c)
{
    if (instance_of(c) && !python_alive()) return fmi2OK; /* a host's teardown after its interpreter ended */
    BEGIN("fmi2Terminate", 1)
    status = call_status(in, "fmi2Terminate", TERMINATE, NULL, 0, 0);
    END
}

static fmi2Status reset(fmi2Component c)
{
    Instance *in = instance_of(c);
    if (!in) return fmi2Error;
    if (!python_usable(in, "fmi2Reset")) return fmi2Fatal;
    PyGILState_STATE gil = PyGILState_Ensure();
    free_strings(in);
    fmi2Status status = reset_model(in);
    in->last_successful_time = 0.0;
    PyGILState_Release(gil);
    return status;
}

static fmi2Status get_real_status(fmi2Component c, const fmi2StatusKind kind, fmi2Real *value)
{
    Instance *in = instance_of(c);
    if (!in || !value) return fmi2Error;
    if (kind != fmi2LastSuccessfulTime) return fmi2Discard;
    *value = in->last_successful_time;
    return fmi2OK;
}

/* -- variables ------------------------------------------------------------------------------------------ */
static PyObject *value_references(const fmi2ValueReference vr[], size_t nvr)
{
    PyObject *list = PyList_New((Py_ssize_t)nvr);
    for (size_t k = 0; list && k < nvr; ++k) {
        PyObject *item = PyLong_FromUnsignedLong(vr[k]);
        if (!item) Py_CLEAR(list);
        else PyList_SET_ITEM(list, (Py_ssize_t)k, item);
    }
    return list;
}

typedef PyObject *ToPython(const void *values, size_t k);
static PyObject *real_to_python(const void *values, size_t k) { return PyFloat_FromDouble(((const fmi2Real *)values)[k]); }
static PyObject *integer_to_python(const void *values, size_t k) { return PyLong_FromLong(((const fmi2Integer *)values)[k]); }
static PyObject *boolean_to_python(const void *values, size_t k)
{
    return PyBool_FromLong(((const fmi2Boolean *)values)[k] != fmi2False);
}
static PyObject *string_to_python(const void *values, size_t k)
{
    const char *text = ((const fmi2String *)values)[k];
    return PyUnicode_DecodeUTF8(text ? text : "", text ? (Py_ssize_t)strlen(text) : 0, "strict");
}

/* Whether a getter or setter has values to move: not for nvr == 0 (status fmi2OK, nothing to do)
   nor for a NULL array (logged; status stays fmi2Error). */
static int arrays_given(Instance *in, const char *fmi_call, const fmi2ValueReference vr[], size_t nvr,
                        const void *values, fmi2Status *status)
{
    if (nvr == 0) {
        *status = fmi2OK;
        return 0;
    }
    if (!vr || !values) {
        log_text(in, fmi2Error, "%s: NULL value reference or value array for %zu values", fmi_call, nvr);
        return 0;
    }
    return 1;
}

static fmi2Status set_values(fmi2Component c, const char *fmi_call, int method, const fmi2ValueReference vr[],
                             size_t nvr, const void *values, ToPython *convert)
{
    BEGIN(fmi_call, 0)
    if (!arrays_given(in, fmi_call, vr, nvr, values, &status)) goto done;
    PyObject *args[2] = {value_references(vr, nvr), PyList_New((Py_ssize_t)nvr)};
    for (size_t k = 0; args[1] && k < nvr; ++k) {
        PyObject *item = convert(values, k);
        if (!item) Py_CLEAR(args[1]);
        else PyList_SET_ITEM(args[1], (Py_ssize_t)k, item);
    }
    if (args[0] && args[1]) {
        status = call_status(in, fmi_call, method, args, 2, 1);
    } else {
        status = report_exception(in, fmi_call);
        enter_error_state(in, fmi_call);
    }
    Py_XDECREF(args[0]);
    Py_XDECREF(args[1]);
    END
}

static fmi2Status set_real(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    return set_values(c, "fmi2SetReal", SET_REAL, vr, nvr, value, real_to_python);
}

static fmi2Status set_integer(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    return set_values(c, "fmi2SetInteger", SET_INTEGER, vr, nvr, value, integer_to_python);
}

static fmi2Status set_boolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    return set_values(c, "fmi2SetBoolean", SET_BOOLEAN, vr, nvr, value, boolean_to_python);
}

static fmi2Status set_string(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    return set_values(c, "fmi2SetString", SET_STRING, vr, nvr, value, string_to_python);
}

/* Writes item k of a getter's result into the C array; 0 (with a Python error set) if it does not fit. */
typedef int FromPython(Instance *in, PyObject *item, void *values, size_t k);

static int real_from_python(Instance *in, PyObject *item, void *values, size_t k)
{
    (void)in;
    double value = PyFloat_AsDouble(item);
    if (value == -1.0 && PyErr_Occurred()) return 0;
    ((fmi2Real *)values)[k] = value;
    return 1;
}

static int integer_from_python(Instance *in, PyObject *item, void *values, size_t k)
{
    (void)in;
    long value = PyLong_AsLong(item);
    if (value == -1 && PyErr_Occurred()) return 0;
    if (value < INT32_MIN || value > INT32_MAX) {
        PyErr_Format(PyExc_OverflowError, "%ld does not fit an fmi2Integer (32 bits)", value);
        return 0;
    }
    ((fmi2Integer *)values)[k] = (fmi2Integer)value;
    return 1;
}

static int boolean_from_python(Instance *in, PyObject *item, void *values, size_t k)
{
    (void)in;
    int truth = PyObject_IsTrue(item);
    if (truth < 0) return 0;
    ((fmi2Boolean *)values)[k] = truth ? fmi2True : fmi2False;
    return 1;
}

static int string_from_python(Instance *in, PyObject *item, void *values, size_t k)
{
    Py_ssize_t size;
    const char *text = PyUnicode_Check(item) ? PyUnicode_AsUTF8AndSize(item, &size) : NULL;
    if (!text) {
        if (!PyErr_Occurred()) PyErr_SetString(PyExc_TypeError, "a String variable's value must be a str");
        return 0;
    }
    char *copy = malloc((size_t)size + 1);
    if (!copy) {
        PyErr_NoMemory();
        return 0;
    }
    memcpy(copy, text, (size_t)size + 1);
    in->strings[in->n_strings++] = copy;
    ((fmi2String *)values)[k] = copy;
    return 1;
}

static fmi2Status get_values(fmi2Component c, const char *fmi_call, int method, const fmi2ValueReference vr[],
                             size_t nvr, void *values, FromPython *convert)
{
    BEGIN(fmi_call, 1)
    if (method == GET_STRING) {
        free_strings(in);
        in->strings = calloc(nvr ? nvr : 1, sizeof *in->strings);
        if (!in->strings) goto done;
    }
    if (!arrays_given(in, fmi_call, vr, nvr, values, &status)) goto done;
    PyObject *args[1] = {value_references(vr, nvr)};
    if (!args[0]) {
        status = report_exception(in, fmi_call);
        goto done;
    }
    PyObject *stack[2] = {in->model, args[0]};
    PyObject *result = PyObject_VectorcallMethod(names[method], stack, 2, NULL);
    Py_DECREF(args[0]);
    if (!result) {
        status = method_failed(in, fmi_call);
        goto done;
    }
    PyObject *sequence = PySequence_Fast(result, "the getter did not return a sequence");
    Py_DECREF(result);
    if (!sequence) {
        drain_log(in);
        status = report_exception(in, fmi_call);
        goto done;
    }
    if ((size_t)PySequence_Fast_GET_SIZE(sequence) != nvr) {
        drain_log(in);
        log_text(in, fmi2Error, "%s: the model returned %zd values for %zu value references", fmi_call,
                 PySequence_Fast_GET_SIZE(sequence), nvr);
        Py_DECREF(sequence);
        goto done;
    }
    status = fmi2OK;
    for (size_t k = 0; k < nvr; ++k) {
        if (!convert(in, PySequence_Fast_GET_ITEM(sequence, k), values, k)) {
            drain_log(in);
            status = report_exception(in, fmi_call);
            break;
        }
    }
    Py_DECREF(sequence);
    if (status == fmi2OK) drain_log(in);
    END
}

static fmi2Status get_real(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    return get_values(c, "fmi2GetReal", GET_REAL, vr, nvr, value, real_from_python);
}

static fmi2Status get_integer(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    return get_values(c, "fmi2GetInteger", GET_INTEGER, vr, nvr, value, integer_from_python);
}

static fmi2Status get_boolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    return get_values(c, "fmi2GetBoolean", GET_BOOLEAN, vr, nvr, value, boolean_from_python);
}

static fmi2Status get_string(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    return get_values(c, "fmi2GetString", GET_STRING, vr, nvr, (void *)value, string_from_python);
}

/* -- saved states ------------------------------------------------------------------------------------- */
static SavedState *saved_state_of(fmi2FMUstate state)
{
    SavedState *saved = (SavedState *)state;
    return saved && saved->magic == STATE_MAGIC ? saved : NULL;
}

static fmi2Status get_fmu_state(fmi2Component c, fmi2FMUstate *handle)
{
    BEGIN("fmi2GetFMUstate", 1)
    if (!handle) {
        log_text(in, fmi2Error, "fmi2GetFMUstate: NULL FMUstate pointer");
        goto done;
    }
    PyObject *stack[1] = {in->model};
    PyObject *state = PyObject_VectorcallMethod(names[GET_FMU_STATE], stack, 1, NULL);
    if (!state) {
        status = method_failed(in, "fmi2GetFMUstate");
        goto done;
    }
    drain_log(in);
    SavedState *saved = saved_state_of(*handle);  /* FMI: a non-NULL *FMUstate is updated in place */
    if (!saved) saved = calloc(1, sizeof *saved);
    if (!saved) {
        Py_DECREF(state);
        log_text(in, fmi2Error, "fmi2GetFMUstate: out of memory");
        goto done;
    }
    saved->magic = STATE_MAGIC;
    Py_XSETREF(saved->state, state);
    Py_CLEAR(saved->bytes);
    *handle = saved;
    status = fmi2OK;
    END
}

static fmi2Status set_fmu_state(fmi2Component c, fmi2FMUstate handle)
{
    BEGIN("fmi2SetFMUstate", 1)
    SavedState *saved = saved_state_of(handle);
    if (!saved) {
        log_text(in, fmi2Error, "fmi2SetFMUstate: not an FMUstate of this FMU (NULL, freed or foreign)");
        goto done;
    }
    PyObject *args[1] = {saved->state};
    in->failed = 0;  /* FMI 2.0: restoring a state saved before is the way out of the error state */
    in->deferred_call[0] = '\0';
    free(in->deferred_message);
    in->deferred_message = NULL;
    status = call_status(in, "fmi2SetFMUstate", SET_FMU_STATE, args, 1, 1);
    END
}

static fmi2Status free_fmu_state(fmi2Component c, fmi2FMUstate *handle)
{
    Instance *in = instance_of(c);
    if (!in) return fmi2Error;
    if (!handle || !*handle) return fmi2OK;
    SavedState *saved = saved_state_of(*handle);
    if (!saved) {
        log_text(in, fmi2Error, "fmi2FreeFMUstate: not an FMUstate of this FMU (freed twice, or foreign)");
        return fmi2Error;
    }
    if (python_alive()) {
        PyGILState_STATE gil = PyGILState_Ensure();
        Py_CLEAR(saved->state);
        Py_CLEAR(saved->bytes);
        PyGILState_Release(gil);
    }
    saved->magic = 0;
    free(saved);
    *handle = NULL;
    return fmi2OK;
}

/* The state's serialisation by the model's _fmu_state_to_bytes, computed once per state. */
static int state_bytes(Instance *in, SavedState *saved, const char *fmi_call)
{
    if (saved->bytes) return 1;
    PyObject *stack[2] = {in->model, saved->state};
    PyObject *bytes = PyObject_VectorcallMethod(names[FMU_STATE_TO_BYTES], stack, 2, NULL);
    if (!bytes) {
        method_failed(in, fmi_call);
        return 0;
    }
    drain_log(in);
    if (!PyBytes_Check(bytes)) {
        log_text(in, fmi2Error, "%s: the model's _fmu_state_to_bytes did not return bytes", fmi_call);
        Py_DECREF(bytes);
        return 0;
    }
    saved->bytes = bytes;
    return 1;
}

static fmi2Status serialized_fmu_state_size(fmi2Component c, fmi2FMUstate handle, size_t *size)
{
    BEGIN("fmi2SerializedFMUstateSize", 1)
    SavedState *saved = saved_state_of(handle);
    if (!saved || !size) {
        log_text(in, fmi2Error, "fmi2SerializedFMUstateSize: not an FMUstate of this FMU, or NULL size");
        goto done;
    }
    if (state_bytes(in, saved, "fmi2SerializedFMUstateSize")) {
        *size = (size_t)PyBytes_GET_SIZE(saved->bytes);
        status = fmi2OK;
    }
    END
}

static fmi2Status serialize_fmu_state(fmi2Component c, fmi2FMUstate handle, fmi2Byte bytes[], size_t size)
{
    BEGIN("fmi2SerializeFMUstate", 1)
    SavedState *saved = saved_state_of(handle);
    if (!saved || !bytes) {
        log_text(in, fmi2Error, "fmi2SerializeFMUstate: not an FMUstate of this FMU, or NULL buffer");
        goto done;
    }
    if (!state_bytes(in, saved, "fmi2SerializeFMUstate")) goto done;
    size_t needed = (size_t)PyBytes_GET_SIZE(saved->bytes);
    if (size < needed) {
        log_text(in, fmi2Error, "fmi2SerializeFMUstate: the buffer has %zu bytes, the state needs %zu "
                 "(fmi2SerializedFMUstateSize)", size, needed);
        goto done;
    }
    memcpy(bytes, PyBytes_AS_STRING(saved->bytes), needed);
    status = fmi2OK;
    END
}

static fmi2Status deserialize_fmu_state(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *handle)
{
    BEGIN("fmi2DeSerializeFMUstate", 1)
    if (!handle || (!bytes && size)) {
        log_text(in, fmi2Error, "fmi2DeSerializeFMUstate: NULL buffer or FMUstate pointer");
        goto done;
    }
    PyObject *data = PyBytes_FromStringAndSize(bytes, (Py_ssize_t)size);
    if (!data) {
        status = report_exception(in, "fmi2DeSerializeFMUstate");
        goto done;
    }
    PyObject *stack[2] = {in->model, data};
    PyObject *state = PyObject_VectorcallMethod(names[FMU_STATE_FROM_BYTES], stack, 2, NULL);
    if (!state) {
        Py_DECREF(data);
        status = method_failed(in, "fmi2DeSerializeFMUstate");
        goto done;
    }
    drain_log(in);
    SavedState *saved = calloc(1, sizeof *saved);
    if (!saved) {
        Py_DECREF(data);
        Py_DECREF(state);
        log_text(in, fmi2Error, "fmi2DeSerializeFMUstate: out of memory");
        goto done;
    }
    saved->magic = STATE_MAGIC;
    saved->state = state;
    saved->bytes = data;
    *handle = saved;
    status = fmi2OK;
    END
}

/* -- the table the loader asks for --------------------------------------------------------------------- */
static const FmuBridge BRIDGE = {
    FMU_BRIDGE_ABI,
    instantiate,
    free_instance,
    set_debug_logging,
    setup_experiment,
    enter_initialization_mode,
    exit_initialization_mode,
    terminate,
    reset,
    get_real,
    get_integer,
    get_boolean,
    get_string,
    set_real,
    set_integer,
    set_boolean,
    set_string,
    get_fmu_state,
    set_fmu_state,
    free_fmu_state,
    serialized_fmu_state_size,
    serialize_fmu_state,
    deserialize_fmu_state,
    do_step,
    get_real_status,
    log_message,
};

EXPORT const FmuBridge *fmu_bridge(int abi)
{
    return abi == FMU_BRIDGE_ABI ? &BRIDGE : NULL;
}
