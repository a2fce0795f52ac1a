/*
 * The interface between the two libraries of the own Linux binary of a Python FMU (EngineMount.fmu,
 * and any pythonfmu FMU the project builds, such as the system example's SpeedProfile.fmu):
 *
 *   binaries/linux64/<id>.so         loader.c: the FMI 2.0 entry points; no libpython symbol,
 *                                    so it always loads; finds or starts an interpreter
 *   binaries/linux64/<id>_bridge.so  bridge.c: the Python C API; dlopen()ed by the loader
 *                                    once an interpreter is in the process
 *   resources/fmu_bridge_helpers.py  the bridge's Python helpers (loading the slave class, error
 *                                    texts), run once per process by each copy of the bridge
 *
 * The loader calls the bridge through the table below, obtained from the bridge's only exported
 * symbol FMU_BRIDGE_ENTRY. Both are compiled from this repository by optimize/fmu/build.py.
 */
#ifndef FMU_BRIDGE_H
#define FMU_BRIDGE_H

#include <stdlib.h>
#include <string.h>

#include "fmi2FunctionTypes.h"

#define FMU_BRIDGE_ABI 1
#define FMU_BRIDGE_ENTRY "fmu_bridge"

/* What the loader found out before the first Python call of an instance. */
typedef struct {
    const char *model_identifier;
    const char *resources;          /* file system path of the FMU's resources/ directory */
    const char *const *site_dirs;   /* NULL-terminated site-packages of the recorded Python */
    int started_python;             /* 1: the loader initialised the interpreter (host without Python) */
    const char *install_hint;       /* interpreter to suggest for `-m pip install`, may be "" */
    int defer_initialization_errors; /* 1: errors before the first fmi2DoStep are returned by it (libcosim) */
} FmuBridgeStart;

typedef fmi2Component FmuBridgeInstantiate(const FmuBridgeStart *start, fmi2String instanceName,
                                             const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                                             fmi2Boolean loggingOn);

typedef struct {
    int abi;
    FmuBridgeInstantiate *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetDebugLoggingTYPE *set_debug_logging;
    fmi2SetupExperimentTYPE *setup_experiment;
    fmi2EnterInitializationModeTYPE *enter_initialization_mode;
    fmi2ExitInitializationModeTYPE *exit_initialization_mode;
    fmi2TerminateTYPE *terminate;
    fmi2ResetTYPE *reset;
    fmi2GetRealTYPE *get_real;
    fmi2GetIntegerTYPE *get_integer;
    fmi2GetBooleanTYPE *get_boolean;
    fmi2GetStringTYPE *get_string;
    fmi2SetRealTYPE *set_real;
    fmi2SetIntegerTYPE *set_integer;
    fmi2SetBooleanTYPE *set_boolean;
    fmi2SetStringTYPE *set_string;
    fmi2GetFMUstateTYPE *get_fmu_state;
    fmi2SetFMUstateTYPE *set_fmu_state;
    fmi2FreeFMUstateTYPE *free_fmu_state;
    fmi2SerializedFMUstateSizeTYPE *serialized_fmu_state_size;
    fmi2SerializeFMUstateTYPE *serialize_fmu_state;
    fmi2DeSerializeFMUstateTYPE *deserialize_fmu_state;
    fmi2DoStepTYPE *do_step;
    fmi2GetRealStatusTYPE *get_real_status;
    /* Logs through the instance's logger (the loader's messages for functions it answers itself). */
    void (*log)(fmi2Component c, fmi2Status status, const char *category, const char *message);
} FmuBridge;

typedef const FmuBridge *FmuBridgeEntry(int abi);

/* FMI 2.0 (2.1.5): the logger's message is printf-like and '#' starts a variable reference, so
 * literal '%' and '#' are doubled. Both libraries log; each gets its own copy of this function.
 * The caller frees the result (NULL: out of memory). */
static inline char *escape_message(const char *text)
{
    size_t extra = 0;
    for (const char *p = text; *p; ++p) extra += (*p == '%' || *p == '#');
    char *out = malloc(strlen(text) + extra + 1);
    if (!out) return NULL;
    char *q = out;
    for (const char *p = text; *p; ++p) {
        *q++ = *p;
        if (*p == '%' || *p == '#') *q++ = *p;
    }
    *q = '\0';
    return out;
}

#endif
