/*
 * <id>.so of the FMI 3.0 build (EngineMount3.fmu): the FMI 3.0 co-simulation entry points over the
 * same bridge (bridge.c) and the same Python slave as the FMI 2.0 build, so both versions compute
 * with one code path and give the same numbers.
 *
 * Everything before the first Python call -- finding or starting an interpreter, the resources
 * file, loading <id>_bridge.so -- is loader.c's, included here without its FMI 2.0 functions.
 * What this file adds is the translation, per call, of FMI 3.0 into the bridge's FMI 2.0 table:
 *
 *   fmi3InstantiateCoSimulation      -> instantiate; the FMI 3.0 logger behind an FMI 2.0 one
 *                                       (messages unescaped: FMI 3.0 messages are not printf-like)
 *   fmi3EnterInitializationMode      -> setup_experiment, then enter_initialization_mode
 *   fmi3Get/SetFloat64, Int32, Boolean, String -> the Real, Integer, Boolean, String functions;
 *                                       Float64 arrays and `time` mapped onto the slave's scalars
 *   fmi3DoStep                       -> do_step; lastSuccessfulTime from get_real_status
 *   FMU states, fmi3Reset, fmi3Terminate, fmi3FreeInstance -> the same functions
 *
 * Every other FMI 3.0 function exists, so that any loader binds the library, and refuses with
 * fmi3Error and a logged reason (modelDescription.xml declares none of those capabilities).
 *
 * Built by optimize/fmu/build.py (--fmi-version 3) as loader.c is, with -DFMU_LOADER_CORE_ONLY.
 */
#define FMU_LOADER_CORE_ONLY
#include "loader.c"

#include <math.h>

#include "fmi3Functions.h"

/* An FMI 3.0 array variable over scalar variables of the slave (row-major). */
typedef struct {
    fmi3ValueReference vr;
    const char *name;
    size_t n;
    const fmi3ValueReference *elements;
} Array3;

/* FMU3_TIME_VR, FMU3_LAST_VR, FMU3_ARRAYS, FMU3_N_ARRAYS: written by the build from the FMI 3.0
 * model description (optimize/fmu/build.py, fmi3_loader_header). */
#include "fmu3_variables.h"

#define INSTANCE3_MAGIC 0x454d4933u /* "EMI3" */

typedef struct {
    unsigned magic;
    fmi2Component component;               /* the bridge's instance */
    fmi3InstanceEnvironment environment;   /* the host's, handed back to its logger */
    fmi3LogMessageCallback log_message;    /* may be NULL */
    fmi2CallbackFunctions callbacks;       /* what the bridge calls; componentEnvironment = this */
    int warned_scalar_view;                /* the host read an array as one value (said once) */
} Instance3;

static Instance3 *instance3_of(fmi3Instance instance)
{
    Instance3 *in = (Instance3 *)instance;
    return in && in->magic == INSTANCE3_MAGIC && in->component ? in : NULL;
}

/* The slave, the bridge and loader.c are FMI 2.0 code and name FMI 2.0 calls and statuses in their
 * messages ("... until fmi2Reset"). A master of this FMU calls FMI 3.0 functions, so every message
 * passes through this table on its way to the FMI 3.0 logger: each FMI 2.0 name, as a whole word,
 * becomes the FMI 3.0 name of the call or status that the master made or gets. One place, for
 * every message of every layer, and the FMI 2.0 build's messages stay as they are. */
static const struct {
    const char *fmi2, *fmi3;
} FMI3_NAMES[] = {
    {"fmi2Instantiate", "fmi3InstantiateCoSimulation"},
    {"fmi2FreeInstance", "fmi3FreeInstance"},
    {"fmi2SetupExperiment", "fmi3EnterInitializationMode"}, /* FMI 3.0 has it as arguments of this call */
    {"fmi2EnterInitializationMode", "fmi3EnterInitializationMode"},
    {"fmi2ExitInitializationMode", "fmi3ExitInitializationMode"},
    {"fmi2Terminate", "fmi3Terminate"},
    {"fmi2Reset", "fmi3Reset"},
    {"fmi2DoStep", "fmi3DoStep"},
    {"fmi2SetDebugLogging", "fmi3SetDebugLogging"},
    {"fmi2GetReal", "fmi3GetFloat64"},
    {"fmi2SetReal", "fmi3SetFloat64"},
    {"fmi2GetInteger", "fmi3GetInt32"},
    {"fmi2SetInteger", "fmi3SetInt32"},
    {"fmi2GetBoolean", "fmi3GetBoolean"},
    {"fmi2SetBoolean", "fmi3SetBoolean"},
    {"fmi2GetString", "fmi3GetString"},
    {"fmi2SetString", "fmi3SetString"},
    {"fmi2GetFMUstate", "fmi3GetFMUState"},
    {"fmi2SetFMUstate", "fmi3SetFMUState"},
    {"fmi2FreeFMUstate", "fmi3FreeFMUState"},
    {"fmi2SerializedFMUstateSize", "fmi3SerializedFMUStateSize"},
    {"fmi2SerializeFMUstate", "fmi3SerializeFMUState"},
    {"fmi2DeSerializeFMUstate", "fmi3DeserializeFMUState"},
    {"FMUstate", "FMUState"},
    {"fmi2OK", "fmi3OK"},
    {"fmi2Warning", "fmi3Warning"},
    {"fmi2Discard", "fmi3Discard"},
    {"fmi2Error", "fmi3Error"},
    {"fmi2Fatal", "fmi3Fatal"},
    {"fmi2Real", "fmi3Float64"},
    {"fmi2Integer", "fmi3Int32"},
    /* the slave names the variable types of FMI 2.0 */
    {"a Real variable", "a Float64 variable"},
    {"a Integer variable", "an Int32 variable"},
    {"of type Real", "of type Float64"},
    {"of type Integer", "of type Int32"},
};

static int word_character(char c) { return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '_'; }

/* `message` with the FMI 3.0 names (FMI3_NAMES); the caller frees it (NULL: out of memory). No
 * FMI 3.0 name is more than twice as long as the FMI 2.0 name it replaces. */
static char *fmi3_names(const char *message)
{
    char *text = malloc(2 * strlen(message) + 1);
    if (!text) return NULL;
    char *q = text;
    for (const char *p = message; *p;) {
        int replaced = 0;
        if (p == message || !word_character(p[-1])) {
            for (size_t k = 0; k < sizeof FMI3_NAMES / sizeof FMI3_NAMES[0]; ++k) {
                size_t n = strlen(FMI3_NAMES[k].fmi2);
                if (strncmp(p, FMI3_NAMES[k].fmi2, n) != 0) continue;
                int plural = p[n] == 's' && !word_character(p[n + 1]) && !strcmp(FMI3_NAMES[k].fmi2, "FMUstate");
                if (!word_character(p[n]) || plural) {
                    size_t m = strlen(FMI3_NAMES[k].fmi3);
                    memcpy(q, FMI3_NAMES[k].fmi3, m);
                    q += m;
                    p += n;
                    replaced = 1;
                    break;
                }
            }
        }
        if (!replaced) *q++ = *p++;
    }
    *q = '\0';
    return text;
}

/* The bridge's FMI 2.0 log call, to the FMI 3.0 logger: "%%" and "##" back to "%" and "#" (FMI 3.0
 * messages are plain text), and the FMI 3.0 names. */
static void log_to_fmi3(fmi2ComponentEnvironment environment, fmi2String instance_name, fmi2Status status,
                        fmi2String category, fmi2String message, ...)
{
    (void)instance_name;
    Instance3 *in = (Instance3 *)environment;
    if (!in || !in->log_message) return;
    size_t length = strlen(message);
    char *plain = malloc(length + 1);
    if (!plain) {
        in->log_message(in->environment, (fmi3Status)status, category, message);
        return;
    }
    char *q = plain;
    for (const char *p = message; *p; ++p) {
        *q++ = *p;
        if ((*p == '%' || *p == '#') && p[1] == *p) ++p;
    }
    *q = '\0';
    char *text = fmi3_names(plain);
    in->log_message(in->environment, (fmi3Status)status, category, text ? text : plain);
    free(text);
    free(plain);
}

static void refuse_without_instance(fmi3LogMessageCallback log_message, fmi3InstanceEnvironment environment,
                                    const char *format, ...)
{
    if (!log_message) return;
    char message[MESSAGE_SIZE];
    va_list args;
    va_start(args, format);
    vsnprintf(message, sizeof message, format, args);
    va_end(args);
    char *text = fmi3_names(message); /* loader.c's reasons (no usable Python, ...) */
    log_message(environment, fmi3Error, "logStatusError", text ? text : message);
    free(text);
}

/* ================================ FMI 3.0 functions ================================================ */
const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate)
{
    void *caller = __builtin_return_address(0);
    (void)requiredIntermediateVariables, (void)nRequiredIntermediateVariables, (void)intermediateUpdate;
    (void)earlyReturnAllowed;
    if (eventModeUsed) {
        refuse_without_instance(logMessage, instanceEnvironment, "%s has no event mode (hasEventMode is false): "
                                "instantiate it with eventModeUsed = false", FMU_MODEL_IDENTIFIER);
        return NULL;
    }
    if (!instantiationToken || strcmp(instantiationToken, FMU_GUID) != 0) {
        refuse_without_instance(logMessage, instanceEnvironment, "instantiation token %s does not match this "
                                "binary's %s: the modelDescription.xml and binaries/ are of different builds of %s",
                                instantiationToken ? instantiationToken : "(null)", FMU_GUID, FMU_MODEL_IDENTIFIER);
        return NULL;
    }
    char resources[PATH_MAX];
    if (!resources_directory(resourcePath, resources, sizeof resources)) {
        refuse_without_instance(logMessage, instanceEnvironment, "cannot use the resource path %s",
                                resourcePath ? resourcePath : "(null)");
        return NULL;
    }
    Instance3 *in = calloc(1, sizeof *in);
    PythonEnvironment *env = malloc(sizeof *env);
    if (!in || !env) {
        free(in);
        free(env);
        refuse_without_instance(logMessage, instanceEnvironment, "out of memory");
        return NULL;
    }
    in->magic = INSTANCE3_MAGIC;
    in->environment = instanceEnvironment;
    in->log_message = logMessage;
    in->callbacks.logger = log_to_fmi3;
    in->callbacks.allocateMemory = calloc;
    in->callbacks.freeMemory = free;
    in->callbacks.componentEnvironment = in;
    read_environment(resources, env);
    char why[MESSAGE_SIZE];
    pthread_mutex_lock(&start_lock);
    int started = start(env, why, sizeof why);
    pthread_mutex_unlock(&start_lock);
    if (!started) {
        refuse_without_instance(logMessage, instanceEnvironment, "%s cannot start Python: %s", FMU_MODEL_IDENTIFIER,
                                why);
    } else {
        FmuBridgeStart start_info = {FMU_MODEL_IDENTIFIER, resources, env->site_dirs, loader_started_python,
                                     env->executable, defer_initialization_errors(caller)};
        in->component = bridge->instantiate(&start_info, instanceName, &in->callbacks, visible, loggingOn);
    }
    free(env);
    if (!in->component) {
        in->magic = 0;
        free(in);
        return NULL;
    }
    return in;
}

void fmi3FreeInstance(fmi3Instance instance)
{
    Instance3 *in = instance3_of(instance);
    if (!in) return;
    bridge->free_instance(in->component);
    in->magic = 0;
    free(in);
}

#define FORWARD3(call)                                                                             \
    Instance3 *in = instance3_of(instance);                                                        \
    if (!in) return fmi3Error;                                                                     \
    return (fmi3Status)bridge->call

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[])
{
    FORWARD3(set_debug_logging(in->component, loggingOn, nCategories, categories));
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    Instance3 *in = instance3_of(instance);
    if (!in) return fmi3Error;
    fmi2Status status = bridge->setup_experiment(in->component, toleranceDefined, tolerance, startTime,
                                                 stopTimeDefined, stopTime);
    if (status > fmi2Warning) return (fmi3Status)status;
    fmi2Status entered = bridge->enter_initialization_mode(in->component);
    return (fmi3Status)(entered > status ? entered : status);
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) { FORWARD3(exit_initialization_mode(in->component)); }

fmi3Status fmi3Terminate(fmi3Instance instance) { FORWARD3(terminate(in->component)); }

fmi3Status fmi3Reset(fmi3Instance instance) { FORWARD3(reset(in->component)); }

/* -- variables --------------------------------------------------------------------------------------
 * The FMI 2.0 slave has scalar variables 0 .. FMU3_TIME_VR - 1. The FMI 3.0 description adds the
 * independent variable `time` (FMU3_TIME_VR: the FMU's current time, read only) and Float64 arrays
 * (FMU3_ARRAYS, up to FMU3_LAST_VR) whose elements are scalar variables, row-major: a getter or
 * setter call is expanded into one call of the bridge on the scalar value references, in call
 * order, so setting an array and one of its elements in one call means the later one in the call
 * wins, as two scalar writes would. FMI 3.0 counts nValues over all the references of a call
 * (an array reference takes as many values as it has elements). */
static const Array3 *array_of(fmi3ValueReference vr)
{
    if (vr <= FMU3_TIME_VR || vr > FMU3_LAST_VR) return NULL;
    for (size_t k = 0; k < FMU3_N_ARRAYS; ++k)
        if (FMU3_ARRAYS[k].vr == vr) return &FMU3_ARRAYS[k];
    return NULL;
}

static void refuse(Instance3 *in, const char *format, ...)
{
    char message[MESSAGE_SIZE];
    va_list args;
    va_start(args, format);
    vsnprintf(message, sizeof message, format, args);
    va_end(args);
    bridge->log(in->component, fmi2Error, "logStatusError", message);
}

/* 1 if the references of a call take n_values values (Float64: an array takes its elements, or
 * one value in a host's scalar view, below), 0 after a logged refusal: a wrong count, a reference
 * that is no variable, or (other types) one of the Float64 variables the slave does not have.
 * *plain: only the slave's own scalars. */
static int values_taken(Instance3 *in, const char *call, int float64, const fmi3ValueReference vr[], size_t nvr,
                        size_t n_values, int *plain, int scalar_view)
{
    size_t count = 0;
    *plain = 1;
    for (size_t k = 0; k < nvr; ++k) {
        if (vr[k] < FMU3_TIME_VR) {
            ++count;
            continue;
        }
        const Array3 *array = array_of(vr[k]);
        if (vr[k] > FMU3_LAST_VR || (vr[k] != FMU3_TIME_VR && !array)) {
            refuse(in, "%s: value reference %u is not a variable of %s (it has 0 to %u)", call, (unsigned)vr[k],
                   FMU_MODEL_IDENTIFIER, (unsigned)FMU3_LAST_VR);
            return 0;
        }
        if (!float64) {
            refuse(in, "%s: value reference %u (%s) is a Float64 variable", call, (unsigned)vr[k],
                   array ? array->name : "time");
            return 0;
        }
        *plain = 0;
        count += array && !scalar_view ? array->n : 1;
    }
    if (count != n_values) {
        refuse(in, "%s: %zu values for %zu value references that take %zu (an array takes one value per element)",
               call, n_values, nvr, count);
        return 0;
    }
    return 1;
}

/* A host that reads an array with one value (nValues == nValueReferences although a reference is an
 * array: fmi4c in ecos 0.7 ignores dimensions) cannot mean FMI 3.0's count, which would be larger.
 * Refusing the whole call would cost it every scalar of the call too (ecos reads all variables in
 * one call and ignores the status), so such a read gets the scalars, NaN in each array's place and
 * fmi3Warning, with the reason logged once per instance. Setters are refused: nothing could say
 * what one value for nine elements means. */
static int scalar_view(const fmi3ValueReference vr[], size_t nvr, size_t n_values)
{
    if (n_values != nvr) return 0;
    for (size_t k = 0; k < nvr; ++k)
        if (array_of(vr[k])) return 1;
    return 0;
}

#define TIME_PLACE ((fmi3ValueReference)-1)
#define NAN_PLACE ((fmi3ValueReference)-2)

/* The scalar value references a call stands for, in call order: TIME_PLACE for time, and in a
 * scalar view NAN_PLACE for an array. */
static fmi3ValueReference *expand(const fmi3ValueReference vr[], size_t nvr, size_t n_values, int view)
{
    fmi3ValueReference *scalars = malloc((n_values ? n_values : 1) * sizeof *scalars);
    if (!scalars) return NULL;
    size_t at = 0;
    for (size_t k = 0; k < nvr; ++k) {
        const Array3 *array = array_of(vr[k]);
        if (array && view) {
            scalars[at++] = NAN_PLACE;
        } else if (array) {
            memcpy(scalars + at, array->elements, array->n * sizeof *scalars);
            at += array->n;
        } else {
            scalars[at++] = vr[k] == FMU3_TIME_VR ? TIME_PLACE : vr[k];
        }
    }
    return scalars;
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 values[],
                          size_t nValues)
{
    Instance3 *in = instance3_of(instance);
    if (!in) return fmi3Error;
    int plain, view = scalar_view(vr, nvr, nValues);
    if (!values_taken(in, "fmi3GetFloat64", 1, vr, nvr, nValues, &plain, view)) return fmi3Error;
    if (plain) return (fmi3Status)bridge->get_real(in->component, vr, nvr, values);
    fmi3ValueReference *scalars = expand(vr, nvr, nValues, view);
    size_t *place = malloc(nValues * sizeof *place);
    fmi3Float64 *got = malloc(nValues * sizeof *got);
    fmi2Status status = scalars && place && got ? fmi2OK : fmi2Error;
    size_t m = 0;
    for (size_t k = 0; status == fmi2OK && k < nValues; ++k) {
        if (scalars[k] == TIME_PLACE) {
            fmi2Real time = 0.0;
            bridge->get_real_status(in->component, fmi2LastSuccessfulTime, &time);
            values[k] = time;
        } else if (scalars[k] == NAN_PLACE) {
            values[k] = NAN;
        } else {
            scalars[m] = scalars[k];
            place[m++] = k;
        }
    }
    if (status == fmi2OK && m) status = bridge->get_real(in->component, scalars, m, got);
    for (size_t j = 0; status <= fmi2Warning && j < m; ++j) values[place[j]] = got[j];
    free(scalars);
    free(place);
    free(got);
    if (view && status <= fmi2Warning) {
        if (!in->warned_scalar_view) {
            in->warned_scalar_view = 1;
            const Array3 *array = NULL;
            for (size_t k = 0; !array && k < nvr; ++k) array = array_of(vr[k]);
            char message[MESSAGE_SIZE];
            snprintf(message, sizeof message, "fmi3GetFloat64 was called with one value per value reference, also "
                     "for arrays (%s has %zu elements): the arrays' places get NaN, the scalars their values. "
                     "FMI 3.0 counts nValues over the elements; a host that cannot read arrays can read their "
                     "scalar elements (said once per instance)", array->name, array->n);
            bridge->log(in->component, fmi2Warning, "logStatusWarning", message);
        }
        status = fmi2Warning;
    }
    return (fmi3Status)status;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float64 values[], size_t nValues)
{
    Instance3 *in = instance3_of(instance);
    if (!in) return fmi3Error;
    int plain;
    if (!values_taken(in, "fmi3SetFloat64", 1, vr, nvr, nValues, &plain, 0)) return fmi3Error;
    if (plain) return (fmi3Status)bridge->set_real(in->component, vr, nvr, values);
    for (size_t k = 0; k < nvr; ++k)
        if (vr[k] == FMU3_TIME_VR) {
            refuse(in, "fmi3SetFloat64: time (value reference %u) is the independent variable and cannot be set; "
                   "no value of this call was set", (unsigned)FMU3_TIME_VR);
            return fmi3Error;
        }
    fmi3ValueReference *scalars = expand(vr, nvr, nValues, 0);
    if (!scalars) return fmi3Error;
    fmi2Status status = bridge->set_real(in->component, scalars, nValues, values);
    free(scalars);
    return (fmi3Status)status;
}

/* The other types have scalars only: one value per value reference. */
static int scalars(Instance3 *in, const char *call, const fmi3ValueReference vr[], size_t nvr, size_t n_values)
{
    int plain;
    return values_taken(in, call, 0, vr, nvr, n_values, &plain, 0);
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Int32 values[],
                        size_t nValues)
{
    Instance3 *in = instance3_of(instance);
    if (!in) return fmi3Error;
    if (!scalars(in, "fmi3GetInt32", vr, nvr, nValues)) return fmi3Error;
    return (fmi3Status)bridge->get_integer(in->component, vr, nvr, values);
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 values[],
                        size_t nValues)
{
    Instance3 *in = instance3_of(instance);
    if (!in) return fmi3Error;
    if (!scalars(in, "fmi3SetInt32", vr, nvr, nValues)) return fmi3Error;
    return (fmi3Status)bridge->set_integer(in->component, vr, nvr, values);
}

/* fmi3Boolean is a C bool, fmi2Boolean an int: converted through a copy. */
fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Boolean values[],
                          size_t nValues)
{
    Instance3 *in = instance3_of(instance);
    if (!in) return fmi3Error;
    if (!scalars(in, "fmi3GetBoolean", vr, nvr, nValues)) return fmi3Error;
    fmi2Boolean *copy = calloc(nvr ? nvr : 1, sizeof *copy);
    if (!copy) return fmi3Error;
    fmi2Status status = bridge->get_boolean(in->component, vr, nvr, values ? copy : NULL);
    for (size_t k = 0; values && k < nvr && status <= fmi2Warning; ++k) values[k] = copy[k] != fmi2False;
    free(copy);
    return (fmi3Status)status;
}

fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Boolean values[], size_t nValues)
{
    Instance3 *in = instance3_of(instance);
    if (!in) return fmi3Error;
    if (!scalars(in, "fmi3SetBoolean", vr, nvr, nValues)) return fmi3Error;
    fmi2Boolean *copy = calloc(nvr ? nvr : 1, sizeof *copy);
    if (!copy) return fmi3Error;
    for (size_t k = 0; values && k < nvr; ++k) copy[k] = values[k] ? fmi2True : fmi2False;
    fmi2Status status = bridge->set_boolean(in->component, vr, nvr, values ? copy : NULL);
    free(copy);
    return (fmi3Status)status;
}

fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3String values[],
                         size_t nValues)
{
    Instance3 *in = instance3_of(instance);
    if (!in) return fmi3Error;
    if (!scalars(in, "fmi3GetString", vr, nvr, nValues)) return fmi3Error;
    return (fmi3Status)bridge->get_string(in->component, vr, nvr, values);
}

fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3String values[],
                         size_t nValues)
{
    Instance3 *in = instance3_of(instance);
    if (!in) return fmi3Error;
    if (!scalars(in, "fmi3SetString", vr, nvr, nValues)) return fmi3Error;
    return (fmi3Status)bridge->set_string(in->component, vr, nvr, values);
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastSuccessfulTime)
{
    Instance3 *in = instance3_of(instance);
    if (!in) return fmi3Error;
    fmi2Status status = bridge->do_step(in->component, currentCommunicationPoint, communicationStepSize,
                                        noSetFMUStatePriorToCurrentPoint);
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (lastSuccessfulTime) {
        fmi2Real time = currentCommunicationPoint;
        bridge->get_real_status(in->component, fmi2LastSuccessfulTime, &time);
        *lastSuccessfulTime = time;
    }
    return (fmi3Status)status;
}

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    FORWARD3(get_fmu_state(in->component, FMUState));
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState)
{
    FORWARD3(set_fmu_state(in->component, FMUState));
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    FORWARD3(free_fmu_state(in->component, FMUState));
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size)
{
    FORWARD3(serialized_fmu_state_size(in->component, FMUState, size));
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size)
{
    FORWARD3(serialize_fmu_state(in->component, FMUState, (fmi2Byte *)serializedState, size));
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState)
{
    FORWARD3(deserialize_fmu_state(in->component, (const fmi2Byte *)serializedState, size, FMUState));
}

/* -- what this FMU does not do: refused with a reason ------------------------------------------------ */
static fmi3Status unsupported3(fmi3Instance instance, const char *what)
{
    Instance3 *in = instance3_of(instance);
    if (!in) return fmi3Error;
    char message[256];
    snprintf(message, sizeof message, "%s is not supported by %s", what, FMU_MODEL_IDENTIFIER);
    bridge->log(in->component, fmi2Error, "logStatusError", message);
    return fmi3Error;
}

#define REFUSE(name, why, ...)                                                                      \
    fmi3Status name(fmi3Instance instance, ##__VA_ARGS__) { return unsupported3(instance, #name " (" why ")"); }
#define SCALAR_TYPE(type)                                                                          \
    REFUSE(fmi3Get##type, "no variable of this type", const fmi3ValueReference vr[], size_t nvr,    \
           fmi3##type values[], size_t nValues)                                                    \
    REFUSE(fmi3Set##type, "no variable of this type", const fmi3ValueReference vr[], size_t nvr,    \
           const fmi3##type values[], size_t nValues)

#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"
SCALAR_TYPE(Float32)
SCALAR_TYPE(Int8)
SCALAR_TYPE(UInt8)
SCALAR_TYPE(Int16)
SCALAR_TYPE(UInt16)
SCALAR_TYPE(UInt32)
SCALAR_TYPE(Int64)
SCALAR_TYPE(UInt64)
REFUSE(fmi3GetBinary, "no Binary variable", const fmi3ValueReference vr[], size_t nvr, size_t valueSizes[],
       fmi3Binary values[], size_t nValues)
REFUSE(fmi3SetBinary, "no Binary variable", const fmi3ValueReference vr[], size_t nvr, const size_t valueSizes[],
       const fmi3Binary values[], size_t nValues)
REFUSE(fmi3GetClock, "no clocks", const fmi3ValueReference vr[], size_t nvr, fmi3Clock values[])
REFUSE(fmi3SetClock, "no clocks", const fmi3ValueReference vr[], size_t nvr, const fmi3Clock values[])
REFUSE(fmi3GetNumberOfVariableDependencies, "no dependency information", fmi3ValueReference vr,
       size_t *nDependencies)
REFUSE(fmi3GetVariableDependencies, "no dependency information", fmi3ValueReference dependent,
       size_t elementIndicesOfDependent[], fmi3ValueReference independents[], size_t elementIndicesOfIndependents[],
       fmi3DependencyKind dependencyKinds[], size_t nDependencies)
REFUSE(fmi3GetDirectionalDerivative, "providesDirectionalDerivatives is false", const fmi3ValueReference unknowns[],
       size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
       fmi3Float64 sensitivity[], size_t nSensitivity)
REFUSE(fmi3GetAdjointDerivative, "providesAdjointDerivatives is false", const fmi3ValueReference unknowns[],
       size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
       fmi3Float64 sensitivity[], size_t nSensitivity)
REFUSE(fmi3EnterConfigurationMode, "no structural parameters")
REFUSE(fmi3ExitConfigurationMode, "no structural parameters")
REFUSE(fmi3GetIntervalDecimal, "no clocks", const fmi3ValueReference vr[], size_t nvr, fmi3Float64 intervals[],
       fmi3IntervalQualifier qualifiers[])
REFUSE(fmi3GetIntervalFraction, "no clocks", const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 counters[],
       fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[])
REFUSE(fmi3GetShiftDecimal, "no clocks", const fmi3ValueReference vr[], size_t nvr, fmi3Float64 shifts[])
REFUSE(fmi3GetShiftFraction, "no clocks", const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 counters[],
       fmi3UInt64 resolutions[])
REFUSE(fmi3SetIntervalDecimal, "no clocks", const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 intervals[])
REFUSE(fmi3SetIntervalFraction, "no clocks", const fmi3ValueReference vr[], size_t nvr, const fmi3UInt64 counters[],
       const fmi3UInt64 resolutions[])
REFUSE(fmi3SetShiftDecimal, "no clocks", const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 shifts[])
REFUSE(fmi3SetShiftFraction, "no clocks", const fmi3ValueReference vr[], size_t nvr, const fmi3UInt64 counters[],
       const fmi3UInt64 resolutions[])
REFUSE(fmi3EvaluateDiscreteStates, "hasEventMode is false")
REFUSE(fmi3UpdateDiscreteStates, "hasEventMode is false", fmi3Boolean *discreteStatesNeedUpdate,
       fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
       fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime)
REFUSE(fmi3EnterEventMode, "hasEventMode is false")
REFUSE(fmi3EnterStepMode, "hasEventMode is false")
REFUSE(fmi3GetOutputDerivatives, "maxOutputDerivativeOrder is 0", const fmi3ValueReference vr[], size_t nvr,
       const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues)
REFUSE(fmi3ActivateModelPartition, "co-simulation only", fmi3ValueReference clockReference,
       fmi3Float64 activationTime)
REFUSE(fmi3EnterContinuousTimeMode, "Model Exchange; this FMU provides co-simulation only")
REFUSE(fmi3CompletedIntegratorStep, "Model Exchange; this FMU provides co-simulation only",
       fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation)
REFUSE(fmi3SetTime, "Model Exchange; this FMU provides co-simulation only", fmi3Float64 time)
REFUSE(fmi3SetContinuousStates, "Model Exchange; this FMU provides co-simulation only",
       const fmi3Float64 continuousStates[], size_t nContinuousStates)
REFUSE(fmi3GetContinuousStateDerivatives, "Model Exchange; this FMU provides co-simulation only",
       fmi3Float64 derivatives[], size_t nContinuousStates)
REFUSE(fmi3GetEventIndicators, "Model Exchange; this FMU provides co-simulation only",
       fmi3Float64 eventIndicators[], size_t nEventIndicators)
REFUSE(fmi3GetContinuousStates, "Model Exchange; this FMU provides co-simulation only",
       fmi3Float64 continuousStates[], size_t nContinuousStates)
REFUSE(fmi3GetNominalsOfContinuousStates, "Model Exchange; this FMU provides co-simulation only",
       fmi3Float64 nominals[], size_t nContinuousStates)
REFUSE(fmi3GetNumberOfEventIndicators, "Model Exchange; this FMU provides co-simulation only",
       size_t *nEventIndicators)
REFUSE(fmi3GetNumberOfContinuousStates, "Model Exchange; this FMU provides co-simulation only",
       size_t *nContinuousStates)
#pragma GCC diagnostic pop

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage)
{
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    refuse_without_instance(logMessage, instanceEnvironment, "%s is a co-simulation FMU; "
                            "fmi3InstantiateModelExchange is not supported", FMU_MODEL_IDENTIFIER);
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption)
{
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    (void)clockUpdate, (void)lockPreemption, (void)unlockPreemption;
    refuse_without_instance(logMessage, instanceEnvironment, "%s is a co-simulation FMU; "
                            "fmi3InstantiateScheduledExecution is not supported", FMU_MODEL_IDENTIFIER);
    return NULL;
}
