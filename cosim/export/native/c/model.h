/*
 * model.h - the interface between the generic FMI co-simulation adapter (adapter.c with the FMI 2.0
 * wrapper fmi2_cs.c or the FMI 3.0 wrapper fmi3_cs.c) and one model (mtu_leg_plant_model.c,
 * tendon_force_nmpc_model.c).
 *
 * The model code knows nothing about FMI calls, states or callbacks; the adapter knows nothing
 * about the physics. Each FMU is compiled from one wrapper + adapter.c + one model file + the C
 * code CasADi generated for it + a generated "config.h" (FMI version, identifier, GUID or
 * instantiation token and the variable table, written by cosim/export/native/variables.py from
 * the same table as the pythonfmu FMU's modelDescription.xml).
 */
#ifndef NATIVE_MODEL_H
#define NATIVE_MODEL_H

#include <stddef.h>

/* The printf dialect of the logging functions. MinGW (win64 builds) is compiled with
 * __USE_MINGW_ANSI_STDIO=1: its own C99 stdio (%zu, C99 snprintf truncation), for which the
 * format checks must be gnu_printf; a plain "printf" there means msvcrt's dialect. */
#if defined __MINGW_PRINTF_FORMAT
#define MODEL_PRINTF_FORMAT __MINGW_PRINTF_FORMAT
#else
#define MODEL_PRINTF_FORMAT printf
#endif

typedef enum { TYPE_REAL, TYPE_INTEGER, TYPE_BOOLEAN, TYPE_STRING } VariableType;
typedef enum { CAUSALITY_PARAMETER, CAUSALITY_INPUT, CAUSALITY_OUTPUT, CAUSALITY_LOCAL } Causality;
typedef enum {
    VARIABILITY_CONSTANT, VARIABILITY_FIXED, VARIABILITY_TUNABLE, VARIABILITY_DISCRETE,
    VARIABILITY_CONTINUOUS
} Variability;

/* One scalar variable; the table is indexed by value reference (0 .. N_VARIABLES - 1). */
typedef struct {
    const char *name;
    VariableType type;
    Causality causality;
    Variability variability;
    double start;              /* start value of a Real, Integer or Boolean (0 if none) */
    const char *start_string;  /* start value of a String (NULL otherwise) */
    const char *unit;          /* unit of a Real ("" if none) */
    int has_range;             /* 1: the value must lie in the range below */
    double low, high;
    int low_inclusive, high_inclusive;
    const char *choices;       /* String: allowed values separated by ", " (NULL: any) */
} VariableInfo;

/* What the adapter gives the model. values[] holds every Real, Integer and Boolean variable by
 * value reference (Integers and Booleans are exact in a double); strings[] every String. */
typedef struct {
    double *values;
    char **strings;
    void *data;    /* MODEL_DATA_SIZE bytes of model memory, zeroed at instantiation and reset;
                      it must hold no pointers (it is copied by fmi2GetFMUstate) */
    void *scratch; /* MODEL_SCRATCH_SIZE bytes of work memory, not part of the FMU state:
                      zeroed at instantiation and whenever a state is set */
    void *host;    /* the FMI instance, for model_log */
} ModelContext;

/* Return codes of the model functions. */
enum { MODEL_OK = 0, MODEL_DISCARD = 1, MODEL_ERROR = 2 };

/* Provided by the adapter: log through the FMI logger callback (is_error: fmi2Error, else fmi2OK
 * with category logAll, forwarded only when debug logging is on). */
void model_log(const ModelContext *ctx, int is_error, const char *format, ...)
#if defined __GNUC__
    __attribute__((format(MODEL_PRINTF_FORMAT, 3, 4)))
#endif
    ;

/* Provided by the adapter: log a warning (fmi2Warning, category logStatusWarning, always
 * forwarded): the model went on, but not quite as asked. */
void model_warn(const ModelContext *ctx, const char *format, ...)
#if defined __GNUC__
    __attribute__((format(printf, 2, 3)))
#endif
    ;

/* Provided by each model. */
extern const size_t MODEL_DATA_SIZE;
extern const size_t MODEL_SCRATCH_SIZE;

/* Checks across variables beyond the per-variable ranges of the table (0: valid; else each
 * problem is logged, naming the variable, the value and what is allowed). */
int model_check_parameters(const ModelContext *ctx);

/* At fmi2ExitInitializationMode: parameters are valid; compute the initial state and outputs. */
int model_initialize(ModelContext *ctx, double start_time);

/* Advance from `time` by `step` [s] with the inputs held. */
int model_do_step(ModelContext *ctx, double time, double step);

/* A tunable parameter changed after initialisation (already range-checked). */
int model_parameters_changed(ModelContext *ctx);

#endif /* NATIVE_MODEL_H */
