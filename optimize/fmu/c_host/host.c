/*
 * A minimal FMI 2.0 co-simulation master written in C: a host process without Python. Compiled with
 * -DHOST_FMI_VERSION=3 it is an FMI 3.0 master instead (fmi3InstantiateCoSimulation, the FMI 3.0
 * getters and setters, fmi3DoStep on binaries/x86_64-linux/ID.so): the same program, so that both
 * versions of an FMU are driven by the same sequence of calls and their outputs can be compared.
 *
 * It loads an extracted FMU's shared library with dlopen(RTLD_NOW | RTLD_LOCAL), as the FMI
 * Library used by OMSimulator and the OSP cosim tools does, instantiates it with a logger that
 * prints every message to standard error, sets parameters by value reference, initialises,
 * takes a fixed number of communication steps and prints the requested outputs as CSV.
 *
 *   host FMU_DIR GUID --step H --steps N [options] [[r|b|i|s:]VR=VALUE ...]
 *
 *   FMU_DIR            the extracted FMU (modelDescription.xml, binaries/, resources/)
 *   GUID               the guid attribute of modelDescription.xml (FMI 3.0: instantiationToken)
 *   --identifier ID    modelIdentifier (default EngineMount): loads binaries/linux64/ID.so
 *                      (FMI 3.0: binaries/x86_64-linux/ID.so)
 *   --instance NAME    instance name (default host)
 *   --start T          start time [s] (default 0)
 *   --step H           communication step size [s]
 *   --steps N          number of communication steps
 *   --output [r|i|b:]VR[:NAME]
 *                      an output to print (repeatable; Real unless i: Integer or b: Boolean;
 *                      NAME is the CSV header)
 *   --logging          instantiate with loggingOn = fmi2True
 *   --runs K           repeat the whole run K times (default 1), each time dlopen() ... dlclose(),
 *                      as a tool does that unloads the FMU between two simulations
 *   --reuse            runs 2..K reuse the instance through fmi2Reset instead
 *   --continue-after-error
 *                      a run that fails (status 5 or 6) does not stop the next one; the exit status
 *                      is then the last run's
 *   --at RUN:STEP:ASSIGNMENT
 *                      set a variable in run RUN only (0: every run) before step STEP (0: before
 *                      initialisation), e.g. --at 1:5:r:96=-10 (96: omega in EngineMount.fmu)
 *   --exit-immediately end with _exit() instead of returning from main(), skipping the exit
 *                      handlers (pythonfmu's stock binary corrupts the heap in them; see below)
 *   r:VR=X  b:VR=X  i:VR=X  s:VR=X   set a Real (default kind), Boolean (true/false/1/0),
 *                      Integer or String variable before initialisation in every run
 *
 * Output (stdout): for every run a header "time,NAME,..." then one row at the start time (after
 * initialisation) and one after every step, numbers printed with %.17g so that they round-trip.
 * Exit status: 0 success, 2 usage, 3 the library could not be loaded, 4 fmi2Instantiate
 * returned NULL, 5 an FMI call returned fmi2Error or fmi2Fatal, 6 fmi2DoStep returned fmi2Discard.
 *
 * Exit: by default the host returns from main() and so runs every exit handler and library
 * destructor, like any tool. EngineMount.fmu's own binary runs nothing at exit. pythonfmu's stock
 * binary (a build without a C compiler) destroys its interpreter state twice there and crashes
 * some exits after the results are out; --exit-immediately avoids that.
 *
 * In the FMI 3.0 build every message names the FMI 3.0 call and status (fmi3DoStep, fmi3Error) and
 * the exit statuses keep their meaning (4: fmi3InstantiateCoSimulation returned NULL).
 *
 * Build: gcc -std=c99 -O2 -I <site-packages>/fmpy/c-code host.c -o host -ldl
 *        gcc -std=c99 -O2 -DHOST_FMI_VERSION=3 -I <site-packages>/fmpy/c-code host.c -o host3 -ldl
 */
#define _XOPEN_SOURCE 700
#include <dlfcn.h>
#include <errno.h>
#include <limits.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "fmi2Functions.h"

#ifndef HOST_FMI_VERSION
#define HOST_FMI_VERSION 2
#endif
#if HOST_FMI_VERSION == 3
#include "fmi3Functions.h"
#define FMI "fmi3"
#define BINARIES "x86_64-linux"
#define REAL_NAME "Float64"
#define INTEGER_NAME "Int32"
#define INSTANTIATE_NAME "fmi3InstantiateCoSimulation"
#elif HOST_FMI_VERSION == 2
#define FMI "fmi2"
#define BINARIES "linux64"
#define REAL_NAME "Real"
#define INTEGER_NAME "Integer"
#define INSTANTIATE_NAME "fmi2Instantiate"
#else
#error "HOST_FMI_VERSION must be 2 or 3"
#endif

#define MAX_OUTPUTS 256
#define MAX_SETS 512

/* fmi3Status has fmi2Status's values for OK ... Fatal: one table for both versions. */
static const char *status_name(fmi2Status status)
{
    switch (status) {
    case fmi2OK: return FMI "OK";
    case fmi2Warning: return FMI "Warning";
    case fmi2Discard: return FMI "Discard";
    case fmi2Error: return FMI "Error";
    case fmi2Fatal: return FMI "Fatal";
    case fmi2Pending: return "fmi2Pending";
    default: return "unknown status";
    }
}

/* FMI 2.0 (2.1.5): in the message '%%' stands for '%' and '##' for '#'. The message is printed,
 * not used as a format string: this logger takes no arguments. */
static void logger(fmi2ComponentEnvironment environment, fmi2String instance_name, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    (void)environment;
    fprintf(stderr, "[%s] %s (%s): ", status_name(status), instance_name ? instance_name : "?",
            category ? category : "");
    for (const char *p = message ? message : ""; *p; ++p) {
        fputc(*p, stderr);
        if ((*p == '%' || *p == '#') && p[1] == *p) ++p;
    }
    fputc('\n', stderr);
    fflush(stderr);
}

#if HOST_FMI_VERSION == 3
/* The FMI 3.0 calls behind the FMI 2.0 signatures the rest of the host uses: FMI 3.0 has the same
 * value references, statuses and sequence (set, initialise, step, get, terminate); it differs in
 * the instantiation, in the start time (an argument of fmi3EnterInitializationMode, not a call of
 * its own), in nValues beside nValueReferences, in a C bool for Boolean, and in fmi3DoStep's
 * results. One FMU is loaded at a time, so its functions live in one static table. */
static struct {
    fmi3InstantiateCoSimulationTYPE *instantiate;
    fmi3FreeInstanceTYPE *free_instance;
    fmi3ResetTYPE *reset;
    fmi3EnterInitializationModeTYPE *enter_initialization_mode;
    fmi3ExitInitializationModeTYPE *exit_initialization_mode;
    fmi3SetFloat64TYPE *set_float64;
    fmi3SetBooleanTYPE *set_boolean;
    fmi3SetInt32TYPE *set_int32;
    fmi3SetStringTYPE *set_string;
    fmi3GetFloat64TYPE *get_float64;
    fmi3GetInt32TYPE *get_int32;
    fmi3GetBooleanTYPE *get_boolean;
    fmi3DoStepTYPE *do_step;
    fmi3TerminateTYPE *terminate;
} fmi3;
static double start_time3; /* fmi2SetupExperiment's start time, for fmi3EnterInitializationMode */

/* FMI 3.0 messages are plain text (no %% or ## escapes); the environment is the instance name. */
static void logger3(fmi3InstanceEnvironment environment, fmi3Status status, fmi3String category, fmi3String message)
{
    fprintf(stderr, "[%s] %s (%s): %s\n", status_name((fmi2Status)status),
            environment ? (const char *)environment : "?", category ? category : "", message ? message : "");
    fflush(stderr);
}

/* resourceLocation is file://DIR/resources (FMI 2.0); FMI 3.0 takes the path with a trailing '/'. */
static fmi2Component instantiate3(fmi2String name, fmi2Type type, fmi2String token, fmi2String resource_location,
                                  const fmi2CallbackFunctions *functions, fmi2Boolean visible, fmi2Boolean logging)
{
    (void)type, (void)functions;
    static char resources[PATH_MAX + 64];
    const char *path = strncmp(resource_location, "file://", 7) ? resource_location : resource_location + 7;
    snprintf(resources, sizeof resources, "%s/", path);
    return fmi3.instantiate(name, token, resources, visible != fmi2False, logging != fmi2False, fmi3False, fmi3False,
                            NULL, 0, (fmi3InstanceEnvironment)name, logger3, NULL);
}
static void free_instance3(fmi2Component c) { fmi3.free_instance(c); }
static fmi2Status reset3(fmi2Component c) { return (fmi2Status)fmi3.reset(c); }
static fmi2Status setup_experiment3(fmi2Component c, fmi2Boolean tolerance_defined, fmi2Real tolerance,
                                    fmi2Real start, fmi2Boolean stop_defined, fmi2Real stop)
{
    (void)c, (void)tolerance_defined, (void)tolerance, (void)stop_defined, (void)stop;
    start_time3 = start;
    return fmi2OK;
}
static fmi2Status enter_initialization_mode3(fmi2Component c)
{
    return (fmi2Status)fmi3.enter_initialization_mode(c, fmi3False, 0.0, start_time3, fmi3False, 0.0);
}
static fmi2Status exit_initialization_mode3(fmi2Component c) { return (fmi2Status)fmi3.exit_initialization_mode(c); }
static fmi2Status set_real3(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real value[])
{
    return (fmi2Status)fmi3.set_float64(c, vr, n, value, n);
}
static fmi2Status set_integer3(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer value[])
{
    return (fmi2Status)fmi3.set_int32(c, vr, n, value, n);
}
static fmi2Status set_string3(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String value[])
{
    return (fmi2Status)fmi3.set_string(c, vr, n, value, n);
}
static fmi2Status get_real3(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real value[])
{
    return (fmi2Status)fmi3.get_float64(c, vr, n, value, n);
}
static fmi2Status get_integer3(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer value[])
{
    return (fmi2Status)fmi3.get_int32(c, vr, n, value, n);
}
/* The host reads and writes one Boolean at a time. */
static fmi2Status set_boolean3(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean value[])
{
    if (n != 1) return fmi2Error;
    fmi3Boolean b = value[0] != fmi2False;
    return (fmi2Status)fmi3.set_boolean(c, vr, 1, &b, 1);
}
static fmi2Status get_boolean3(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean value[])
{
    if (n != 1) return fmi2Error;
    fmi3Boolean b = fmi3False;
    fmi2Status status = (fmi2Status)fmi3.get_boolean(c, vr, 1, &b, 1);
    value[0] = b ? fmi2True : fmi2False;
    return status;
}
static fmi2Status do_step3(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_set_prior)
{
    fmi3Boolean event_handling_needed, terminate_simulation, early_return;
    fmi3Float64 last_successful_time;
    fmi2Status status = (fmi2Status)fmi3.do_step(c, t, h, no_set_prior != fmi2False, &event_handling_needed,
                                                 &terminate_simulation, &early_return, &last_successful_time);
    if (status <= fmi2Warning && (early_return || terminate_simulation)) {
        fprintf(stderr, "host: fmi3DoStep returned early at t = %.17g%s\n", last_successful_time,
                terminate_simulation ? " and asks to terminate" : "");
        return fmi2Discard;
    }
    return status;
}
static fmi2Status terminate3(fmi2Component c) { return (fmi2Status)fmi3.terminate(c); }
#endif

static void usage(void)
{
    fprintf(stderr, "usage: host FMU_DIR GUID --step H --steps N [--identifier ID] [--instance NAME] "
                    "[--start T] [--output [r|i|b:]VR[:NAME]]... [--logging] [--runs K] [--reuse] "
                    "[--continue-after-error] [--at RUN:STEP:ASSIGNMENT]... [--exit-immediately] "
                    "[[r|b|i|s:]VR=VALUE]...\n");
}

static int parse_double(const char *text, double *value)
{
    char *end = NULL;
    errno = 0;
    *value = strtod(text, &end);
    return end != text && *end == '\0' && errno != ERANGE;
}

static int parse_ulong(const char *text, unsigned long *value)
{
    char *end = NULL;
    errno = 0;
    *value = strtoul(text, &end, 10);
    return end != text && *end == '\0' && errno != ERANGE && text[0] != '-';
}

typedef struct {
    char kind; /* r, b, i, s */
    fmi2ValueReference vr;
    const char *text;
    double real;
    unsigned long run;  /* 0: every run */
    unsigned long step; /* 0: before initialisation; k: before the k-th step */
} Assignment;

typedef struct {
    char kind; /* r, i, b */
    fmi2ValueReference vr;
    const char *name;
} Output;

typedef struct {
    const char *library_path;
    const char *resources;
    const char *guid;
    const char *instance_name;
    double start, step;
    unsigned long steps;
    int logging;
    const Output *outputs;
    size_t n_outputs;
    const Assignment *sets;
    size_t n_sets;
} Run;

typedef struct {
    void *library;
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2ResetTYPE *reset;
    fmi2SetupExperimentTYPE *setup_experiment;
    fmi2EnterInitializationModeTYPE *enter_initialization_mode;
    fmi2ExitInitializationModeTYPE *exit_initialization_mode;
    fmi2SetRealTYPE *set_real;
    fmi2SetBooleanTYPE *set_boolean;
    fmi2SetIntegerTYPE *set_integer;
    fmi2SetStringTYPE *set_string;
    fmi2GetRealTYPE *get_real;
    fmi2GetIntegerTYPE *get_integer;
    fmi2GetBooleanTYPE *get_boolean;
    fmi2DoStepTYPE *do_step;
    fmi2TerminateTYPE *terminate;
} Api;

static int load(const Run *run, Api *api)
{
    memset(api, 0, sizeof *api);
    api->library = dlopen(run->library_path, RTLD_NOW | RTLD_LOCAL);
    if (!api->library) {
        fprintf(stderr, "host: cannot load the FMU: %s\n", dlerror());
        return 3;
    }
#if HOST_FMI_VERSION == 3
#define LOAD3(field, name, adapter)                                                                \
    *(void **)(&fmi3.field) = dlsym(api->library, name);                                           \
    if (!fmi3.field) {                                                                             \
        fprintf(stderr, "host: %s has no function %s: %s\n", run->library_path, name, dlerror());  \
        return 3;                                                                                  \
    }                                                                                              \
    api->adapter = adapter##3;
    LOAD3(instantiate, "fmi3InstantiateCoSimulation", instantiate)
    LOAD3(free_instance, "fmi3FreeInstance", free_instance)
    LOAD3(reset, "fmi3Reset", reset)
    api->setup_experiment = setup_experiment3;
    LOAD3(enter_initialization_mode, "fmi3EnterInitializationMode", enter_initialization_mode)
    LOAD3(exit_initialization_mode, "fmi3ExitInitializationMode", exit_initialization_mode)
    LOAD3(set_float64, "fmi3SetFloat64", set_real)
    LOAD3(set_boolean, "fmi3SetBoolean", set_boolean)
    LOAD3(set_int32, "fmi3SetInt32", set_integer)
    LOAD3(set_string, "fmi3SetString", set_string)
    LOAD3(get_float64, "fmi3GetFloat64", get_real)
    LOAD3(get_int32, "fmi3GetInt32", get_integer)
    LOAD3(get_boolean, "fmi3GetBoolean", get_boolean)
    LOAD3(do_step, "fmi3DoStep", do_step)
    LOAD3(terminate, "fmi3Terminate", terminate)
#undef LOAD3
#else
#define LOAD(field, name)                                                                          \
    *(void **)(&api->field) = dlsym(api->library, name);                                           \
    if (!api->field) {                                                                             \
        fprintf(stderr, "host: %s has no function %s: %s\n", run->library_path, name, dlerror());  \
        return 3;                                                                                  \
    }
    LOAD(instantiate, "fmi2Instantiate")
    LOAD(free_instance, "fmi2FreeInstance")
    LOAD(reset, "fmi2Reset")
    LOAD(setup_experiment, "fmi2SetupExperiment")
    LOAD(enter_initialization_mode, "fmi2EnterInitializationMode")
    LOAD(exit_initialization_mode, "fmi2ExitInitializationMode")
    LOAD(set_real, "fmi2SetReal")
    LOAD(set_boolean, "fmi2SetBoolean")
    LOAD(set_integer, "fmi2SetInteger")
    LOAD(set_string, "fmi2SetString")
    LOAD(get_real, "fmi2GetReal")
    LOAD(get_integer, "fmi2GetInteger")
    LOAD(get_boolean, "fmi2GetBoolean")
    LOAD(do_step, "fmi2DoStep")
    LOAD(terminate, "fmi2Terminate")
#undef LOAD
#endif
    return 0;
}

#define CHECK(call, label)                                                                         \
    do {                                                                                           \
        fmi2Status status_ = (call);                                                               \
        if (status_ > fmi2Warning) {                                                               \
            fprintf(stderr, "host: %s returned %s\n", label, status_name(status_));                \
            return status_ == fmi2Discard ? 6 : 5;                                                 \
        }                                                                                          \
    } while (0)

/* The assignments of run `number` due before step `step` (0: before initialisation). */
static int apply(const Run *run, const Api *api, fmi2Component c, unsigned long number, unsigned long step)
{
    for (size_t k = 0; k < run->n_sets; ++k) {
        const Assignment *set = &run->sets[k];
        if ((set->run && set->run != number) || set->step != step) continue;
        char label[64];
        snprintf(label, sizeof label, "setting value reference %u", (unsigned)set->vr);
        if (set->kind == 'r') {
            CHECK(api->set_real(c, &set->vr, 1, &set->real), label);
        } else if (set->kind == 'b') {
            fmi2Boolean value = (!strcmp(set->text, "true") || !strcmp(set->text, "1")) ? fmi2True : fmi2False;
            CHECK(api->set_boolean(c, &set->vr, 1, &value), label);
        } else if (set->kind == 'i') {
            fmi2Integer value = (fmi2Integer)strtol(set->text, NULL, 10);
            CHECK(api->set_integer(c, &set->vr, 1, &value), label);
        } else {
            fmi2String value = set->text;
            CHECK(api->set_string(c, &set->vr, 1, &value), label);
        }
    }
    return 0;
}

static int print_outputs(const Run *run, const Api *api, fmi2Component c, double time)
{
    printf("%.17g", time);
    for (size_t k = 0; k < run->n_outputs; ++k) {
        const Output *out = &run->outputs[k];
        if (out->kind == 'i') {
            fmi2Integer value;
            CHECK(api->get_integer(c, &out->vr, 1, &value), FMI "Get" INTEGER_NAME);
            printf(",%d", (int)value);
        } else if (out->kind == 'b') {
            fmi2Boolean value;
            CHECK(api->get_boolean(c, &out->vr, 1, &value), FMI "GetBoolean");
            printf(",%d", value ? 1 : 0);
        } else {
            fmi2Real value;
            CHECK(api->get_real(c, &out->vr, 1, &value), FMI "Get" REAL_NAME);
            printf(",%.17g", value);
        }
    }
    printf("\n");
    return 0;
}

/* One run on an instantiated (or reset) component: set, initialise, step, print, terminate. */
static int simulate(const Run *run, const Api *api, fmi2Component c, unsigned long number)
{
    int status = apply(run, api, c, number, 0);
    if (status) return status;
    CHECK(api->setup_experiment(c, fmi2False, 0.0, run->start, fmi2False, 0.0), "fmi2SetupExperiment");  /* FMI 3.0: no call */
    CHECK(api->enter_initialization_mode(c), FMI "EnterInitializationMode");
    CHECK(api->exit_initialization_mode(c), FMI "ExitInitializationMode");
    printf("time");
    for (size_t k = 0; k < run->n_outputs; ++k) printf(",%s", run->outputs[k].name);
    printf("\n");
    double time = run->start;
    for (unsigned long k = 0; k <= run->steps; ++k) {
        if (k > 0) {
            if ((status = apply(run, api, c, number, k))) return status;
            char label[96];
            snprintf(label, sizeof label, FMI "DoStep(t = %.17g, h = %.17g)", time, run->step);
            fflush(stdout);
            CHECK(api->do_step(c, time, run->step, fmi2True), label);
            time += run->step;
        }
        if ((status = print_outputs(run, api, c, time))) return status;
    }
    fflush(stdout);
    CHECK(api->terminate(c), FMI "Terminate");
    return 0;
}

static fmi2Component instantiate(const Run *run, const Api *api)
{
    static const fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c = api->instantiate(run->instance_name, fmi2CoSimulation, run->guid, run->resources, &callbacks,
                                       fmi2False, run->logging ? fmi2True : fmi2False);
    if (!c) fprintf(stderr, "host: " INSTANTIATE_NAME " returned NULL\n");
    return c;
}

static void close_library(Api *api, fmi2Component *c)
{
    if (*c) api->free_instance(*c);
    *c = NULL;
    if (api->library) dlclose(api->library);
    api->library = NULL;
}

static int parse_assignment(char *spec, Assignment *set)
{
    char kind = 'r';
    if (spec[0] && spec[1] == ':') {
        kind = spec[0];
        spec += 2;
    }
    char *equals = strchr(spec, '=');
    unsigned long vr;
    if (!equals) return 0;
    *equals = '\0';
    if (!strchr("rbis", kind) || !parse_ulong(spec, &vr) || (kind == 'r' && !parse_double(equals + 1, &set->real)))
        return 0;
    set->kind = kind;
    set->vr = (fmi2ValueReference)vr;
    set->text = equals + 1;
    return 1;
}

int main(int argc, char **argv)
{
    static Output outputs[MAX_OUTPUTS];
    static Assignment sets[MAX_SETS];
    Run run = {0};
    unsigned long runs = 1;
    int have_step = 0, have_steps = 0, exit_immediately = 0, reuse = 0, continue_after_error = 0;
    const char *identifier = "EngineMount";

    run.instance_name = "host";
    run.outputs = outputs;
    run.sets = sets;
    if (argc < 3) {
        usage();
        return 2;
    }
    const char *fmu_dir = argv[1];
    run.guid = argv[2];
    for (int k = 3; k < argc; ++k) {
        char *arg = argv[k];
        if (!strcmp(arg, "--logging")) {
            run.logging = 1;
        } else if (!strcmp(arg, "--exit-immediately")) {
            exit_immediately = 1;
        } else if (!strcmp(arg, "--reuse")) {
            reuse = 1;
        } else if (!strcmp(arg, "--continue-after-error")) {
            continue_after_error = 1;
        } else if (!strcmp(arg, "--identifier") && k + 1 < argc) {
            identifier = argv[++k];
        } else if (!strcmp(arg, "--instance") && k + 1 < argc) {
            run.instance_name = argv[++k];
        } else if (!strcmp(arg, "--start") && k + 1 < argc) {
            if (!parse_double(argv[++k], &run.start)) { usage(); return 2; }
        } else if (!strcmp(arg, "--step") && k + 1 < argc) {
            if (!parse_double(argv[++k], &run.step)) { usage(); return 2; }
            have_step = 1;
        } else if (!strcmp(arg, "--steps") && k + 1 < argc) {
            if (!parse_ulong(argv[++k], &run.steps)) { usage(); return 2; }
            have_steps = 1;
        } else if (!strcmp(arg, "--runs") && k + 1 < argc) {
            if (!parse_ulong(argv[++k], &runs) || runs == 0) { usage(); return 2; }
        } else if (!strcmp(arg, "--output") && k + 1 < argc) {
            char *spec = argv[++k];
            char kind = 'r';
            if (spec[0] && spec[1] == ':' && strchr("rib", spec[0])) {
                kind = spec[0];
                spec += 2;
            }
            char *colon = strchr(spec, ':');
            unsigned long vr;
            if (colon) *colon = '\0';
            if (run.n_outputs == MAX_OUTPUTS || !parse_ulong(spec, &vr)) { usage(); return 2; }
            outputs[run.n_outputs].kind = kind;
            outputs[run.n_outputs].vr = (fmi2ValueReference)vr;
            outputs[run.n_outputs].name = colon ? colon + 1 : spec;
            ++run.n_outputs;
        } else if (!strcmp(arg, "--at") && k + 1 < argc) {
            char *spec = argv[++k];
            char *first = strchr(spec, ':');
            char *second = first ? strchr(first + 1, ':') : NULL;
            if (!second || run.n_sets == MAX_SETS) { usage(); return 2; }
            *first = *second = '\0';
            Assignment *set = &sets[run.n_sets];
            if (!parse_ulong(spec, &set->run) || !parse_ulong(first + 1, &set->step)
                || !parse_assignment(second + 1, set)) {
                fprintf(stderr, "host: cannot read --at %s:%s:%s\n", spec, first + 1, second + 1);
                return 2;
            }
            ++run.n_sets;
        } else if (strchr(arg, '=') && arg[0] != '-') {
            if (run.n_sets == MAX_SETS || !parse_assignment(arg, &sets[run.n_sets])) {
                fprintf(stderr, "host: cannot read the assignment %s\n", argv[k]);
                return 2;
            }
            ++run.n_sets;
        } else {
            usage();
            return 2;
        }
    }
    if (!have_step || !have_steps) {
        usage();
        return 2;
    }

    char absolute[PATH_MAX];
    if (!realpath(fmu_dir, absolute)) {
        fprintf(stderr, "host: %s: %s\n", fmu_dir, strerror(errno));
        return 2;
    }
    static char library_path[PATH_MAX + 64], resources[PATH_MAX + 64];
    snprintf(library_path, sizeof library_path, "%s/binaries/" BINARIES "/%s.so", absolute, identifier);
    snprintf(resources, sizeof resources, "file://%s/resources", absolute);
    run.library_path = library_path;
    run.resources = resources;

    Api api = {0};
    fmi2Component component = NULL;
    int status = 0;
    for (unsigned long k = 1; k <= runs; ++k) {
        if (component && reuse) {
            fmi2Status reset = api.reset(component);
            if (reset > fmi2Warning) {
                fprintf(stderr, "host: " FMI "Reset returned %s\n", status_name(reset));
                status = 5;
                break;
            }
        } else {
            if ((status = load(&run, &api))) break;
            if (!(component = instantiate(&run, &api))) {
                status = 4;
                close_library(&api, &component);
                break;
            }
        }
        status = simulate(&run, &api, component, k);
        fflush(stdout);
        if (status) fprintf(stderr, "host: run %lu failed (exit status %d)\n", k, status);
        if (!reuse || k == runs) close_library(&api, &component);
        if (status && !continue_after_error) break;
    }
    close_library(&api, &component);
    fflush(stdout);
    fflush(stderr);
    if (exit_immediately) _exit(status);
    return status;
}
