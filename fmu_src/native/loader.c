/*
 * EngineMount.so: the FMI 2.0 co-simulation entry points of EngineMount.fmu on Linux.
 *
 * This library references no libpython symbol, so it always loads (pythonfmu's stock wrapper
 * needs libpython preloaded, or fails with "undefined symbol: _Py_NoneStruct"). At the first
 * fmi2Instantiate it makes sure that a CPython of the version it was compiled for runs in the
 * process:
 *
 *   (a) a host that is itself Python (fmpy, libcosimpy, ecospy, ...): its interpreter is used;
 *   (b) otherwise the libpython recorded by the build (engine-mount build-fmu) in resources/python-environment.txt
 *       (or named by ENGINE_MOUNT_PYTHON_LIBRARY / _HOME / _PATH) is loaded with RTLD_GLOBAL and
 *       started with an isolated PyConfig. Every failure -- no libpython, another version, a
 *       home without a standard library, a PyStatus error -- becomes a logged fmi2Error and a
 *       NULL instance, never a Py_FatalError that ends the host.
 *
 * It then loads EngineMount_bridge.so (bridge.c, the Python C API) from its own directory and
 * forwards the FMI calls to it. The interpreter is never finalised: it lives until the process
 * exits, and nothing of this FMU runs at exit (no destructors, no Py_Finalize), which is what
 * makes exits safe.
 *
 * Built by optimize/fmu/build.py (engine-mount build-fmu, python build_fmu.py):
 *   cc -std=c11 -O2 -fPIC -shared -fvisibility=hidden -I<Python include> -I<FMI 2.0 headers>
 *      -DFMU_MODEL_IDENTIFIER='"EngineMount"' -DFMU_GUID='"{...}"'
 *      loader.c -o EngineMount.so -ldl -lpthread
 * Python.h is included for PyConfig, PyStatus and the version numbers only: every Python function
 * is called through a pointer from dlsym().
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <link.h>
#include <limits.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include <Python.h>

#include "fmi2Functions.h"
#include "fmu_bridge.h"

#ifndef FMU_MODEL_IDENTIFIER
#error "define FMU_MODEL_IDENTIFIER (the modelIdentifier of modelDescription.xml)"
#endif
#ifndef FMU_GUID
#error "define FMU_GUID (the guid of modelDescription.xml)"
#endif

#define STRINGIFY_(x) #x
#define STRINGIFY(x) STRINGIFY_(x)
#define PYTHON_VERSION STRINGIFY(PY_MAJOR_VERSION) "." STRINGIFY(PY_MINOR_VERSION)
#define CONFIG_NAME "python-environment.txt"
#define BRIDGE_SUFFIX "_bridge.so"
#define MAX_SITE_DIRS 64
#define MESSAGE_SIZE 4096
#define CONFIG_TEXT_SIZE 65536

/* -- what the first successful start leaves for every later instance ------------------------- */
static pthread_mutex_t start_lock = PTHREAD_MUTEX_INITIALIZER;
static const FmuBridge *bridge;  /* non-NULL once an interpreter runs and the bridge is loaded */
static int loader_started_python;         /* this copy of the loader initialised the interpreter */

/* -- logging before an instance exists ---------------------------------------------------------- */
__attribute__((unused)) static void log_error(const fmi2CallbackFunctions *functions, fmi2String instance_name, const char *format, ...)
{
    char message[MESSAGE_SIZE];
    va_list args;
    va_start(args, format);
    vsnprintf(message, sizeof message, format, args);
    va_end(args);
    if (!functions || !functions->logger) return;
    char *escaped = escape_message(message);
    functions->logger(functions->componentEnvironment, instance_name ? instance_name : "", fmi2Error,
                      "logStatusError", escaped ? escaped : FMU_MODEL_IDENTIFIER ": out of memory");
    free(escaped);
}

/* -- paths ------------------------------------------------------------------------------------------ */
static int own_directory(char *out, size_t size)
{
    Dl_info info;
    if (!dladdr((void *)&own_directory, &info) || !info.dli_fname) return 0;
    char resolved[PATH_MAX];
    if (!realpath(info.dli_fname, resolved)) return 0;
    char *slash = strrchr(resolved, '/');
    if (!slash) return 0;
    *slash = '\0';
    return snprintf(out, size, "%s", resolved) < (int)size;
}

static int hex_value(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* The file system path of fmuResourceLocation (file:///a%20b, file://localhost/a, file:/a or /a);
 * without one, resources/ beside binaries/linux64/ of this library. */
static int resources_directory(const char *location, char *out, size_t size)
{
    if (!location || !*location) {
        char binaries[PATH_MAX];
        if (!own_directory(binaries, sizeof binaries)) return 0;
        return snprintf(out, size, "%s/../../resources", binaries) < (int)size;
    }
    const char *path = location;
    if (!strncmp(path, "file://localhost/", 17)) path += 16;
    else if (!strncmp(path, "file:///", 8)) path += 7;
    else if (!strncmp(path, "file:/", 6)) path += 5;
    size_t n = 0;
    for (const char *p = path; *p; ++p) {
        if (n + 1 >= size) return 0;
        if (*p == '%' && hex_value(p[1]) >= 0 && hex_value(p[2]) >= 0) {
            out[n++] = (char)(hex_value(p[1]) * 16 + hex_value(p[2]));
            p += 2;
        } else {
            out[n++] = *p;
        }
    }
    while (n > 1 && out[n - 1] == '/') --n;
    out[n] = '\0';
    return 1;
}

static int is_file(const char *path)
{
    struct stat s;
    return stat(path, &s) == 0 && S_ISREG(s.st_mode);
}

/* -- resources/python-environment.txt and the environment overrides -------------------------------- */
typedef struct {
    char file[PATH_MAX + 64];
    int file_found;
    char library[PATH_MAX];
    const char *library_source;
    char home[PATH_MAX];
    const char *home_source;
    char executable[PATH_MAX];
    char site_text[CONFIG_TEXT_SIZE];
    const char *site_dirs[MAX_SITE_DIRS + 1];
    size_t n_site_dirs;
    const char *site_source;
} PythonEnvironment;

static void copy_text(char *out, size_t size, const char *text)
{
    snprintf(out, size, "%s", text);
}

static void add_site_dir(PythonEnvironment *env, size_t *used, const char *dir, size_t length)
{
    if (!length || env->n_site_dirs == MAX_SITE_DIRS || *used + length + 1 > sizeof env->site_text) return;
    char *slot = env->site_text + *used;
    memcpy(slot, dir, length);
    slot[length] = '\0';
    *used += length + 1;
    env->site_dirs[env->n_site_dirs++] = slot;
    env->site_dirs[env->n_site_dirs] = NULL;
}

static void read_environment(const char *resources, PythonEnvironment *env)
{
    memset(env, 0, sizeof *env);
    size_t used = 0;
    snprintf(env->file, sizeof env->file, "%s/" CONFIG_NAME, resources);
    env->library_source = env->home_source = env->site_source = "resources/" CONFIG_NAME;
    FILE *file = fopen(env->file, "r");
    if (file) {
        env->file_found = 1;
        char line[PATH_MAX + 64];
        while (fgets(line, sizeof line, file)) {
            line[strcspn(line, "\r\n")] = '\0';
            char *equals = strchr(line, '=');
            if (line[0] == '#' || !equals) continue;
            *equals = '\0';
            const char *value = equals + 1;
            if (!strcmp(line, "library")) copy_text(env->library, sizeof env->library, value);
            else if (!strcmp(line, "home")) copy_text(env->home, sizeof env->home, value);
            else if (!strcmp(line, "executable")) copy_text(env->executable, sizeof env->executable, value);
            else if (!strcmp(line, "path")) add_site_dir(env, &used, value, strlen(value));
        }
        fclose(file);
    }
    const char *override = getenv("ENGINE_MOUNT_PYTHON_LIBRARY");
    if (override && *override) {
        copy_text(env->library, sizeof env->library, override);
        env->library_source = "ENGINE_MOUNT_PYTHON_LIBRARY";
    }
    override = getenv("ENGINE_MOUNT_PYTHON_HOME");
    if (override && *override) {
        copy_text(env->home, sizeof env->home, override);
        env->home_source = "ENGINE_MOUNT_PYTHON_HOME";
    }
    override = getenv("ENGINE_MOUNT_PYTHON_PATH");
    if (override) {  /* replaces the recorded list; empty means none */
        env->n_site_dirs = 0;
        env->site_dirs[0] = NULL;
        used = 0;
        env->site_source = "ENGINE_MOUNT_PYTHON_PATH";
        for (const char *p = override; *p;) {
            size_t length = strcspn(p, ":");
            add_site_dir(env, &used, p, length);
            p += length;
            if (*p == ':') ++p;
        }
    }
}

/* -- hosts that cannot take fmi2Error during initialisation ---------------------------------------- */
/* libcosim (the cosim command line, libcosimc, libcosimpy) runs fmi2EnterInitializationMode,
 * fmi2ExitInitializationMode and the start values in thread-pool tasks without a try/catch
 * (fixed_step_algorithm::impl::initialize): an fmi2Error there ends the whole process with
 * std::terminate. For an instance that libcosim creates (the caller of fmi2Instantiate is in a
 * library named libcosim*, or in a program named cosim*) the FMU logs such errors when they
 * happen but returns them from the first fmi2DoStep, which libcosim handles. Other instances in
 * the same process (fmpy beside libcosimpy) are not affected.
 * ENGINE_MOUNT_DEFER_INITIALIZATION_ERRORS=1 or =0 forces the choice. */
static const char *base_name(const char *path)
{
    const char *slash = path ? strrchr(path, '/') : NULL;
    return slash ? slash + 1 : (path ? path : "");
}

static int defer_initialization_errors(void *caller)
{
    const char *choice = getenv("ENGINE_MOUNT_DEFER_INITIALIZATION_ERRORS");
    if (choice && *choice) return strcmp(choice, "0") != 0;
    Dl_info info;
    if (!caller || !dladdr(caller, &info) || !info.dli_fname) return 0;
    if (!strncmp(base_name(info.dli_fname), "libcosim", 8)) return 1;
    char executable[PATH_MAX];
    ssize_t n = readlink("/proc/self/exe", executable, sizeof executable - 1);
    if (n <= 0) return 0;
    executable[n] = '\0';
    char caller_path[PATH_MAX];
    int in_program = !info.dli_fname[0] || (realpath(info.dli_fname, caller_path) && !strcmp(caller_path, executable));
    return in_program && !strncmp(base_name(executable), "cosim", 5);
}

/* -- starting the interpreter ----------------------------------------------------------------------- */
typedef struct {
    int (*is_initialized)(void);
    int (*is_core_initialized)(void);  /* optional: detects an earlier failed start */
    const char *(*get_version)(void);
    void (*pre_config_init)(PyPreConfig *);
    PyStatus (*pre_initialize)(const PyPreConfig *);
    void (*config_init)(PyConfig *);
    PyStatus (*config_set_string)(PyConfig *, wchar_t **, const char *);
    PyStatus (*initialize_from_config)(const PyConfig *);
    void (*config_clear)(PyConfig *);
    int (*status_exception)(PyStatus);
    PyThreadState *(*save_thread)(void);
} PythonApi;

static int find_loaded_libpython(struct dl_phdr_info *info, size_t size, void *data)
{
    (void)size;
    const char *name = info->dlpi_name;
    if (!name || !*name) return 0;
    const char *base = strrchr(name, '/');
    base = base ? base + 1 : name;
    if (strncmp(base, "libpython3", 10) != 0) return 0;
    snprintf((char *)data, PATH_MAX, "%s", name);
    return 1;
}

static int load_api(void *library, PythonApi *api, const char *where, char *why, size_t n)
{
#define SYMBOL(field, name)                                                                           \
    *(void **)(&api->field) = dlsym(library, name);                                                   \
    if (!api->field) {                                                                                \
        snprintf(why, n, "%s is not a usable libpython %s: it has no %s", where, PYTHON_VERSION, name); \
        return 0;                                                                                     \
    }
    SYMBOL(is_initialized, "Py_IsInitialized")
    SYMBOL(get_version, "Py_GetVersion")
    SYMBOL(pre_config_init, "PyPreConfig_InitIsolatedConfig")
    SYMBOL(pre_initialize, "Py_PreInitialize")
    SYMBOL(config_init, "PyConfig_InitIsolatedConfig")
    SYMBOL(config_set_string, "PyConfig_SetBytesString")
    SYMBOL(initialize_from_config, "Py_InitializeFromConfig")
    SYMBOL(config_clear, "PyConfig_Clear")
    SYMBOL(status_exception, "PyStatus_Exception")
    SYMBOL(save_thread, "PyEval_SaveThread")
#undef SYMBOL
    *(void **)(&api->is_core_initialized) = dlsym(library, "_Py_IsCoreInitialized");
    return 1;
}

static void describe_status(PyStatus status, char *out, size_t n)
{
    if (status.func && status.err_msg) snprintf(out, n, "%s: %s", status.func, status.err_msg);
    else if (status.err_msg) snprintf(out, n, "%s", status.err_msg);
    else snprintf(out, n, "exit status %d", status.exitcode);
}

static int valid_home(const PythonEnvironment *env, char *why, size_t n)
{
    char probe[PATH_MAX + 64];
    if (!env->home[0]) {
        snprintf(why, n, "no Python home is recorded in %s: set ENGINE_MOUNT_PYTHON_HOME to sys.base_prefix of a "
                 "Python %s", env->file, PYTHON_VERSION);
        return 0;
    }
    snprintf(probe, sizeof probe, "%s/lib/python%d%d.zip", env->home, PY_MAJOR_VERSION, PY_MINOR_VERSION);
    if (is_file(probe)) return 1;
    snprintf(probe, sizeof probe, "%s/lib/python" PYTHON_VERSION "/encodings/__init__.py", env->home);
    char os_module[PATH_MAX + 64];
    snprintf(os_module, sizeof os_module, "%s/lib/python" PYTHON_VERSION "/os.py", env->home);
    if (is_file(probe) && is_file(os_module)) return 1;
    snprintf(why, n, "the Python home %s (from %s) holds no standard library of Python %s (no %s): set "
             "ENGINE_MOUNT_PYTHON_HOME to sys.base_prefix of that Python", env->home, env->home_source,
             PYTHON_VERSION, is_file(os_module) ? probe : os_module);
    return 0;
}

static int initialise(const PythonApi *api, const PythonEnvironment *env, char *why, size_t n)
{
    if (!valid_home(env, why, n)) return 0;
    char reason[MESSAGE_SIZE];
    PyPreConfig pre;
    api->pre_config_init(&pre);
    pre.utf8_mode = 1;  /* file names and text independent of the host's locale */
    PyStatus status = api->pre_initialize(&pre);
    if (api->status_exception(status)) {
        describe_status(status, reason, sizeof reason);
        snprintf(why, n, "Python %s at %s failed to start: %s", PYTHON_VERSION, env->home, reason);
        return 0;
    }
    /* Isolated: no PYTHON* variables, no user site, no signal handlers (the host keeps its Ctrl-C),
     * the host's stdio untouched. No site import: the recorded site-packages (and only they) are
     * added by the bridge, so the interpreter sees what the building one saw. */
    PyConfig config;
    api->config_init(&config);
    config.site_import = 0;
    char program[PATH_MAX + 64];
    snprintf(program, sizeof program, "%s/bin/python" PYTHON_VERSION, env->home);
    status = api->config_set_string(&config, &config.home, env->home);
    if (!api->status_exception(status) && is_file(program))
        status = api->config_set_string(&config, &config.program_name, program);
    if (!api->status_exception(status)) status = api->initialize_from_config(&config);
    api->config_clear(&config);
    if (api->status_exception(status)) {
        describe_status(status, reason, sizeof reason);
        snprintf(why, n, "Python %s at %s (home from %s) failed to start: %s", PYTHON_VERSION, env->home,
                 env->home_source, reason);
        return 0;
    }
    api->save_thread();  /* release the GIL: every FMI call takes it with PyGILState_Ensure */
    return 1;
}

static int version_matches(const char *version)
{
    size_t length = strlen(PYTHON_VERSION);
    return !strncmp(version, PYTHON_VERSION, length) && (version[length] == '.' || version[length] == ' '
                                                         || version[length] == '\0' || version[length] == '+');
}

/* Makes sure an interpreter runs and the bridge is loaded; 0 with a message in `why` if not. */
static int start(const PythonEnvironment *env, char *why, size_t n)
{
    if (bridge) return 1;
    void *python = NULL;
    char where[PATH_MAX + 64] = "this process";
    if (dlsym(RTLD_DEFAULT, "Py_IsInitialized")) {
        python = RTLD_DEFAULT;  /* the host is Python, links libpython, or preloaded it */
    } else {
        char loaded[PATH_MAX] = "";
        if (dl_iterate_phdr(find_loaded_libpython, loaded)) {  /* loaded privately by someone: share it */
            python = dlopen(loaded, RTLD_NOW | RTLD_GLOBAL | RTLD_NOLOAD);
            snprintf(where, sizeof where, "%s (already loaded)", loaded);
        }
        if (!python) {
            if (!env->library[0]) {
                snprintf(why, n, "no libpython is recorded in %s (%s): this FMU was built with a Python without a "
                         "shared library, so it runs only in a host that is itself Python %s; rebuild it with a "
                         "shared Python or set ENGINE_MOUNT_PYTHON_LIBRARY to a libpython%s.so",
                         env->file, env->file_found ? "no library= line" : "the file is missing", PYTHON_VERSION,
                         PYTHON_VERSION);
                return 0;
            }
            python = dlopen(env->library, RTLD_NOW | RTLD_GLOBAL);
            if (!python) {
                snprintf(why, n, "cannot load libpython %s (from %s): %s; set ENGINE_MOUNT_PYTHON_LIBRARY to the "
                         "libpython%s.so of a Python %s", env->library, env->library_source, dlerror(),
                         PYTHON_VERSION, PYTHON_VERSION);
                return 0;
            }
            snprintf(where, sizeof where, "%s", env->library);
        }
    }
    PythonApi api;
    if (!load_api(python, &api, where, why, n)) return 0;
    const char *version = api.get_version();
    if (!version_matches(version)) {
        /* the version number only ("3.12.1", not the build and compiler text after it), so the
         * message is whole whatever Py_GetVersion appends */
        snprintf(why, n, "%s's binary was built for Python %s, but the Python in %s is %.*s; run it in a Python %s "
                 "process, or rebuild the FMU (engine-mount build-fmu) with this one", FMU_MODEL_IDENTIFIER,
                 PYTHON_VERSION, where, (int)strcspn(version, " "), version, PYTHON_VERSION);
        return 0;
    }
    if (!api.is_initialized()) {
        if (api.is_core_initialized && api.is_core_initialized()) {
            snprintf(why, n, "an earlier attempt to start Python %s in this process failed half-way; the process "
                     "cannot start it again: fix the Python settings and restart the host", PYTHON_VERSION);
            return 0;
        }
        if (!initialise(&api, env, why, n)) return 0;
        loader_started_python = 1;
    }

    char directory[PATH_MAX], path[PATH_MAX + 64];
    if (!own_directory(directory, sizeof directory)) {
        snprintf(why, n, "cannot tell where %s.so itself is (dladdr failed)", FMU_MODEL_IDENTIFIER);
        return 0;
    }
    snprintf(path, sizeof path, "%s/%s" BRIDGE_SUFFIX, directory, FMU_MODEL_IDENTIFIER);
    void *library = dlopen(path, RTLD_NOW | RTLD_LOCAL);  /* never closed: it holds Python objects */
    if (!library) {
        snprintf(why, n, "cannot load %s: %s", path, dlerror());
        return 0;
    }
    FmuBridgeEntry *entry = NULL;
    *(void **)(&entry) = dlsym(library, FMU_BRIDGE_ENTRY);
    const FmuBridge *table = entry ? entry(FMU_BRIDGE_ABI) : NULL;
    if (!table || table->abi != FMU_BRIDGE_ABI) {
        snprintf(why, n, "%s is not the bridge of this loader (ABI %d expected)", path, FMU_BRIDGE_ABI);
        return 0;
    }
    bridge = table;
    return 1;
}

#ifndef FMU_LOADER_CORE_ONLY /* loader3.c includes what is above for its FMI 3.0 entry points */
/* ================================ FMI 2.0 functions ================================================ */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    void *caller = __builtin_return_address(0); /* who instantiates: see defer_initialization_errors */
    if (fmuType != fmi2CoSimulation) {
        log_error(functions, instanceName, "%s is a co-simulation FMU; fmi2Instantiate was asked for model exchange",
                  FMU_MODEL_IDENTIFIER);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, FMU_GUID) != 0) {
        log_error(functions, instanceName, "GUID %s does not match this binary's %s: the modelDescription.xml and "
                  "binaries/ are of different builds of %s", fmuGUID ? fmuGUID : "(null)", FMU_GUID,
                  FMU_MODEL_IDENTIFIER);
        return NULL;
    }
    char resources[PATH_MAX];
    if (!resources_directory(fmuResourceLocation, resources, sizeof resources)) {
        log_error(functions, instanceName, "cannot use the resource location %s",
                  fmuResourceLocation ? fmuResourceLocation : "(null)");
        return NULL;
    }
    PythonEnvironment *env = malloc(sizeof *env);
    if (!env) {
        log_error(functions, instanceName, "out of memory");
        return NULL;
    }
    read_environment(resources, env);
    char why[MESSAGE_SIZE];
    pthread_mutex_lock(&start_lock);
    int started = start(env, why, sizeof why);
    pthread_mutex_unlock(&start_lock);
    fmi2Component component = NULL;
    if (!started) {
        log_error(functions, instanceName, "%s cannot start Python: %s", FMU_MODEL_IDENTIFIER, why);
    } else {
        FmuBridgeStart start_info = {FMU_MODEL_IDENTIFIER, resources, env->site_dirs,
                                       loader_started_python, env->executable, defer_initialization_errors(caller)};
        component = bridge->instantiate(&start_info, instanceName, functions, visible, loggingOn);
    }
    free(env);
    return component;
}

/* Every other call goes to the bridge; without a bridge there can be no instance. */
#define FORWARD(call) return bridge && c ? bridge->call : fmi2Error

void fmi2FreeInstance(fmi2Component c)
{
    if (bridge && c) bridge->free_instance(c);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    FORWARD(set_debug_logging(c, loggingOn, nCategories, categories));
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    FORWARD(setup_experiment(c, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime));
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { FORWARD(enter_initialization_mode(c)); }

fmi2Status fmi2ExitInitializationMode(fmi2Component c) { FORWARD(exit_initialization_mode(c)); }

fmi2Status fmi2Terminate(fmi2Component c) { FORWARD(terminate(c)); }

fmi2Status fmi2Reset(fmi2Component c) { FORWARD(reset(c)); }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    FORWARD(get_real(c, vr, nvr, value));
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    FORWARD(get_integer(c, vr, nvr, value));
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    FORWARD(get_boolean(c, vr, nvr, value));
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    FORWARD(get_string(c, vr, nvr, value));
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    FORWARD(set_real(c, vr, nvr, value));
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    FORWARD(set_integer(c, vr, nvr, value));
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    FORWARD(set_boolean(c, vr, nvr, value));
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    FORWARD(set_string(c, vr, nvr, value));
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) { FORWARD(get_fmu_state(c, FMUstate)); }

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) { FORWARD(set_fmu_state(c, FMUstate)); }

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) { FORWARD(free_fmu_state(c, FMUstate)); }

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    FORWARD(serialized_fmu_state_size(c, FMUstate, size));
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    FORWARD(serialize_fmu_state(c, FMUstate, serializedState, size));
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    FORWARD(deserialize_fmu_state(c, serializedState, size, FMUstate));
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    FORWARD(do_step(c, currentCommunicationPoint, communicationStepSize, noSetFMUStatePriorToCurrentPoint));
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    FORWARD(get_real_status(c, s, value));
}

/* -- what this FMU does not do (modelDescription.xml says so): refused, with a reason ------------ */
static fmi2Status unsupported(fmi2Component c, const char *what)
{
    if (bridge && c) {
        char message[256];
        snprintf(message, sizeof message, "%s is not supported by %s", what, FMU_MODEL_IDENTIFIER);
        bridge->log(c, fmi2Error, "logStatusError", message);
    }
    return fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    (void)vUnknown_ref, (void)nUnknown, (void)vKnown_ref, (void)nKnown, (void)dvKnown, (void)dvUnknown;
    return unsupported(c, "fmi2GetDirectionalDerivative (providesDirectionalDerivative is false)");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "fmi2SetRealInputDerivatives (canInterpolateInputs is false)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "fmi2GetRealOutputDerivatives (maxOutputDerivativeOrder is 0)");
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    return unsupported(c, "fmi2CancelStep (fmi2DoStep never returns fmi2Pending)");
}

/* fmi2DoStep is synchronous and never asks to terminate: no pending status, no terminate request. */
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    (void)s, (void)value;
    return bridge && c ? fmi2Discard : fmi2Error;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)s, (void)value;
    return bridge && c ? fmi2Discard : fmi2Error;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    if (!bridge || !c) return fmi2Error;
    if (s != fmi2Terminated || !value) return fmi2Discard;
    *value = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    (void)s, (void)value;
    return bridge && c ? fmi2Discard : fmi2Error;
}

/* -- Model Exchange: not provided (modelDescription.xml has no <ModelExchange>) ------------------------ */
/* Some loaders (fmuloader) bind every FMI 2.0 symbol when they open the library, whichever interface
 * they will use; without these the library fails to load there with "undefined symbol". Each
 * refuses with fmi2Error and says why, as FMI 2.0 asks of a function an FMU does not support. */
#define MODEL_EXCHANGE_ONLY(call) unsupported(c, call " (Model Exchange; this FMU provides co-simulation only)")

fmi2Status fmi2EnterEventMode(fmi2Component c) { return MODEL_EXCHANGE_ONLY("fmi2EnterEventMode"); }

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *eventInfo)
{
    (void)eventInfo;
    return MODEL_EXCHANGE_ONLY("fmi2NewDiscreteStates");
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { return MODEL_EXCHANGE_ONLY("fmi2EnterContinuousTimeMode"); }

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation)
{
    (void)noSetFMUStatePriorToCurrentPoint, (void)enterEventMode, (void)terminateSimulation;
    return MODEL_EXCHANGE_ONLY("fmi2CompletedIntegratorStep");
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time)
{
    (void)time;
    return MODEL_EXCHANGE_ONLY("fmi2SetTime");
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx)
{
    (void)x, (void)nx;
    return MODEL_EXCHANGE_ONLY("fmi2SetContinuousStates");
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx)
{
    (void)derivatives, (void)nx;
    return MODEL_EXCHANGE_ONLY("fmi2GetDerivatives");
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni)
{
    (void)eventIndicators, (void)ni;
    return MODEL_EXCHANGE_ONLY("fmi2GetEventIndicators");
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx)
{
    (void)x, (void)nx;
    return MODEL_EXCHANGE_ONLY("fmi2GetContinuousStates");
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx)
{
    (void)x_nominal, (void)nx;
    return MODEL_EXCHANGE_ONLY("fmi2GetNominalsOfContinuousStates");
}

#endif /* FMU_LOADER_CORE_ONLY */
