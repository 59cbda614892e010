/*
 * adapter.h - the FMI-version-free half of the native FMUs' FMI adapters.
 *
 * One instance layout, logging, value checks by value reference, start values and the FMU state
 * (copies and their serialised form) for both wrappers: fmi2_cs.c (FMI 2.0) and fmi3_cs.c
 * (FMI 3.0), each a thin layer of API functions and its call-sequence state machine over this
 * (as modelica Reference-FMUs' src/cosimulation.c serves its fmi2Functions.c and
 * fmi3Functions.c). The generated config.h says which wrapper an FMU is compiled with
 * (FMI_VERSION); the model behind model.h knows neither.
 */
#ifndef NATIVE_ADAPTER_H
#define NATIVE_ADAPTER_H

#include <stdarg.h>
#include <stddef.h>

#include "model.h"
#include "config.h"

#if FMI_VERSION == 2
#include "fmi2Functions.h"
#elif FMI_VERSION == 3
#include "fmi3Functions.h"
#else
#error "config.h must define FMI_VERSION as 2 or 3"
#endif

/* Status codes: the numbers of fmi2Status and fmi3Status (OK .. Fatal) are the same. */
enum { STATUS_OK = 0, STATUS_WARNING = 1, STATUS_DISCARD = 2, STATUS_ERROR = 3, STATUS_FATAL = 4,
       STATUS_PENDING = 5 };

/* The states of both state machines (FMI 3.0 uses STEP_COMPLETE as its Step Mode; its errors
 * lead to TERMINATED, so it never enters STEP_FAILED or ERROR). */
typedef enum {
    STATE_INSTANTIATED = 1 << 0,
    STATE_INITIALIZATION = 1 << 1,
    STATE_STEP_COMPLETE = 1 << 2,
    STATE_STEP_FAILED = 1 << 3,
    STATE_TERMINATED = 1 << 4,
    STATE_ERROR = 1 << 5,
    STATE_FATAL = 1 << 6
} InstanceState;

#define MESSAGE_SIZE 1024
#define MAX_STRING 256

typedef struct {
    char *name;
#if FMI_VERSION == 2
    fmi2CallbackFunctions callbacks;
#else
    fmi3InstanceEnvironment environment;
    fmi3LogMessageCallback log_message;
#endif
    int logging_on;
    InstanceState state;
    double start_time;
    double time;
    int stop_time_defined;
    double stop_time;
    int terminate_requested;
    int last_step_status;
    double values[N_VARIABLES];
    char *strings[N_VARIABLES];
    unsigned char *data; /* MODEL_DATA_SIZE bytes */
    unsigned char *scratch; /* MODEL_SCRATCH_SIZE bytes */
    ModelContext context;
    int collecting;               /* 1: remember error messages as the reason of a refusal */
    int reasons;                  /* error messages remembered */
    char reason[MESSAGE_SIZE]; /* the last one, without the identifier prefix */
} Instance;

/* A copy of everything that defines an instance's behaviour (fmi2GetFMUstate, fmi3GetFMUState). */
typedef struct {
    unsigned int magic;
    InstanceState state;
    double start_time, time, stop_time;
    int stop_time_defined, terminate_requested;
    int last_step_status;
    double values[N_VARIABLES];
    char *strings[N_VARIABLES];
    unsigned char *data; /* MODEL_DATA_SIZE bytes */
} Snapshot;

/* ---- provided by the wrapper (fmi2_cs.c or fmi3_cs.c) ---- */
/* Hand one finished message to the host's logger callback (if any). */
void adapter_emit(const Instance *inst, int status, const char *category, const char *text);
/* Memory of the instance (FMI 2.0: the host's callbacks if given; FMI 3.0: calloc/free). */
void *adapter_allocate(const Instance *inst, size_t n, size_t size);
void adapter_release(const Instance *inst, void *p);
/* The name of a state in this version's words. */
const char *adapter_state_name(InstanceState state);

/* ---- logging ---- */
void log_message(Instance *inst, int status, const char *format, ...)
#if defined __GNUC__
    __attribute__((format(MODEL_PRINTF_FORMAT, 3, 4)))
#endif
    ;
/* Start remembering error messages as the reason of the refusal being prepared. */
void collect(Instance *inst);
/* Refuse a call made in the wrong state (logged; the instance keeps its state). */
int allowed(Instance *inst, const char *function, int mask);

/* ---- memory, start values ---- */
char *duplicate(const Instance *inst, const char *text);
void free_strings(const Instance *inst, char **strings);
/* Start values of every variable, and a zeroed model memory. 0 on success. */
int set_start_values(Instance *inst);
/* The model context of a fresh instance (after its memory is allocated). */
void attach_context(Instance *inst);

/* ---- value checks ---- */
int value_allowed(Instance *inst, const VariableInfo *v, double value);
int string_allowed(Instance *inst, const VariableInfo *v, const char *value);
int all_values_allowed(Instance *inst);
const VariableInfo *lookup(Instance *inst, const char *function, unsigned int vr,
                           VariableType type);
/* May v be read in the current state? get_mask: states in which every variable may be read;
 * start_mask: states in which parameters and inputs may be read. */
int readable(Instance *inst, const char *function, const VariableInfo *v, int get_mask,
             int start_mask);
int settable(Instance *inst, const char *function, const VariableInfo *v);
/* Tell the model that parameters changed after initialisation (0: accepted, else logged). */
int tunables_changed(Instance *inst, int changed);

/* ---- FMU state ---- */
/* The instance into *state (a reused snapshot or a new one); 0 on success (else logged). */
int snapshot_take(Instance *inst, const char *function, Snapshot **state);
/* The snapshot into the instance; 0 on success (else logged). */
int snapshot_restore(Instance *inst, const char *function, const Snapshot *s);
void snapshot_free(const Instance *inst, Snapshot *s);
size_t serialized_size(void);
/* Serialise s into bytes (size >= serialized_size()); 0 on success (else logged). */
int snapshot_serialize(Instance *inst, const char *function, const Snapshot *s,
                       unsigned char *bytes, size_t size);
/* A new snapshot from untrusted bytes (each field checked), replacing *state; 0 on success
 * (else logged, naming the check that failed). */
int snapshot_deserialize(Instance *inst, const char *function, const unsigned char *bytes,
                         size_t size, Snapshot **state);

#endif /* NATIVE_ADAPTER_H */
