/* The periodic excitation forecast (excitation_forecast.h has the formulas). */
#include <math.h>

#include "excitation_forecast.h"

est_int excitation_forecast_settings_size(void) { return (est_int)sizeof(ExcitationForecastSettings); }
est_int excitation_forecast_state_size(void) { return (est_int)sizeof(ExcitationForecastState); }
est_int excitation_forecast_max_period_samples(void) { return EXCITATION_FORECAST_MAX_PERIOD_SAMPLES; }
est_int excitation_forecast_max_periods_kept(void) { return EXCITATION_FORECAST_MAX_PERIODS_KEPT; }

/* The ring's length for these settings: the longest period twice, plus the current sample. */
static est_int history_size(const ExcitationForecastSettings *s) { return 2 * s->max_period + 1; }

/* x mod m in [0, m) for any sign of x (C's % truncates towards zero). */
static est_int floor_mod(est_int x, est_int m) {
    est_int r = x % m;
    return r < 0 ? r + m : r;
}

/* x rounded to the nearest whole number, halves to even (Python's round), whatever the host's
 * rounding mode. x finite and small (a period in samples). */
static est_int round_half_even(double x) {
    double whole = floor(x);
    double fraction = x - whole;   /* exact for |x| < 2^52 */
    if (fraction > 0.5 || (fraction == 0.5 && fmod(whole, 2.0) != 0.0)) whole += 1.0;
    return (est_int)whole;
}

/* A sequence of n numbers term(context, i), i < n, summed the way numpy sums an array, so both
 * round alike: numpy's pairwise summation (blocks of 8 partial sums up to 128 terms, halves
 * above; below 8 terms one running sum from -0.0). */
typedef double (*term_at)(const void *context, est_int i);

static double pairwise_sum(term_at term, const void *context, est_int first, est_int n) {
    if (n < 8) {
        double sum = -0.0;
        for (est_int i = 0; i < n; ++i) sum += term(context, first + i);
        return sum;
    }
    if (n <= 128) {
        double partial[8];
        est_int i;
        for (int j = 0; j < 8; ++j) partial[j] = term(context, first + j);
        for (i = 8; i < n - n % 8; i += 8)
            for (int j = 0; j < 8; ++j) partial[j] += term(context, first + i + j);
        double sum = ((partial[0] + partial[1]) + (partial[2] + partial[3]))
                     + ((partial[4] + partial[5]) + (partial[6] + partial[7]));
        for (; i < n; ++i) sum += term(context, first + i);
        return sum;
    }
    est_int half = n / 2;
    half -= half % 8;
    return pairwise_sum(term, context, first, half)
           + pairwise_sum(term, context, first + half, n - half);
}

/* The kept periods and their mean, as terms of a sum. */
typedef struct {
    const double *periods;
    double mean;
} PeriodTerms;

static double period_at(const void *context, est_int i) {
    return ((const PeriodTerms *)context)->periods[i];
}

static double squared_deviation_at(const void *context, est_int i) {
    const PeriodTerms *terms = (const PeriodTerms *)context;
    double deviation = terms->periods[i] - terms->mean;
    return deviation * deviation;
}

static est_int periods_in_ring(const ExcitationForecastSettings *s, const ExcitationForecastState *st) {
    return st->period_count < s->periods_kept ? st->period_count : s->periods_kept;
}

/* The mean of the kept periods [samples] (last_period while none is measured); numpy's mean:
 * a whole-array sum (from 0.0) over the count. */
static double mean_period(const ExcitationForecastSettings *s, const ExcitationForecastState *st,
                          est_int last_period) {
    est_int n = periods_in_ring(s, st);
    if (n == 0) return (double)last_period;
    PeriodTerms terms = {st->periods, 0.0};
    return (0.0 + pairwise_sum(period_at, &terms, 0, n)) / (double)n;
}

/* The sample standard deviation of the kept periods [samples]; the prior CV x mean until three
 * are measured. numpy's std(ddof=1): sqrt(sum((p - mean)^2) / (n - 1)). */
static double period_deviation(const ExcitationForecastSettings *s,
                               const ExcitationForecastState *st, double mean) {
    est_int n = periods_in_ring(s, st);
    if (n < 3) return s->prior_period_variability * mean;
    PeriodTerms terms = {st->periods, 0.0};
    terms.mean = (0.0 + pairwise_sum(period_at, &terms, 0, n)) / (double)n;
    return sqrt((0.0 + pairwise_sum(squared_deviation_at, &terms, 0, n)) / (double)(n - 1));
}

est_int excitation_forecast_state_check(const ExcitationForecastSettings *settings,
                                        const ExcitationForecastState *state) {
    const ExcitationForecastSettings *s = settings;
    const ExcitationForecastState *st = state;
    /* far below overflow of the index arithmetic (count + offsets) */
    const est_int most_samples = (est_int)1 << 52;
    for (est_int i = 0; i < EXCITATION_FORECAST_HISTORY_SIZE; ++i)
        if (!isfinite(st->history[i])) return 1;
    for (est_int i = 0; i < EXCITATION_FORECAST_MAX_PERIODS_KEPT; ++i) {
        double p = st->periods[i];
        if (!(p == 0.0 || (p >= (double)s->min_period && p <= (double)s->max_period)) || p != floor(p))
            return 2;
    }
    if (st->period_count < 0 || st->period_count > most_samples) return 3;
    if (st->count < 0 || st->count > most_samples) return 4;
    if (st->onset_count < 0 || st->onset_count > 2) return 5;
    if (st->onset_count > 0 && (st->onset < 0 || st->onset >= st->count)) return 6;
    if (st->onset_count > 1 && (st->previous_onset < 0 || st->previous_onset >= st->onset)) return 7;
    if (!isfinite(st->last)) return 8;
    if (!isfinite(st->high)) return 9;
    if (!isfinite(st->low)) return 10;
    if (st->armed != 0 && st->armed != 1) return 11;
    return 0;
}

const char *excitation_forecast_state_field(est_int field) {
    static const char *const names[] = {"", "history", "periods", "period_count", "count",
                                        "onset_count", "onset", "previous_onset", "last", "high",
                                        "low", "armed"};
    return field >= 1 && field <= 11 ? names[field] : "";
}

void excitation_forecast_reset(const ExcitationForecastSettings *settings,
                               ExcitationForecastState *state) {
    (void)settings;
    for (est_int i = 0; i < EXCITATION_FORECAST_HISTORY_SIZE; ++i) state->history[i] = 0.0;
    for (est_int i = 0; i < EXCITATION_FORECAST_MAX_PERIODS_KEPT; ++i) state->periods[i] = 0.0;
    state->period_count = 0;
    state->count = 0;
    state->onset_count = 0;
    state->onset = 0;
    state->previous_onset = 0;
    state->last = 0.0;
    state->high = 0.0;
    state->low = 0.0;
    state->armed = 1;
}

void excitation_forecast_record(const ExcitationForecastSettings *settings,
                                ExcitationForecastState *state, double excitation) {
    const ExcitationForecastSettings *s = settings;
    ExcitationForecastState *st = state;
    double e = isfinite(excitation) ? excitation : st->last;
    st->history[st->count % history_size(s)] = e;
    st->count += 1;
    st->last = e;
    /* envelope of the recent range: follows a new extreme at once, relaxes towards the other
     * over about max_period; the first sample starts it (a reset's zeros were never measured:
     * with them a resting level of 0.1 would already be a range) */
    if (st->count == 1) st->high = st->low = e;
    double relax = (1.0 / (double)s->max_period) * (st->high - st->low);
    double high_relaxed = st->high - relax;
    double low_relaxed = st->low + relax;
    st->high = high_relaxed > e ? high_relaxed : e;
    st->low = low_relaxed < e ? low_relaxed : e;
    double span = st->high - st->low;
    if (!(span > EXCITATION_FORECAST_MIN_PULSE_RANGE)) return;
    double level = 0.5 * (st->low + st->high);
    double band = EXCITATION_FORECAST_CROSSING_BAND * span;
    if (e < level - band) st->armed = 1;
    /* armed: below the band since the last crossing, so a rise over any number of samples
     * makes one crossing, at the first sample at or above the band */
    if (st->armed && e >= level + band) {
        st->armed = 0;
        est_int onset = st->count - 1;
        if (st->onset_count > 0) {
            est_int period = onset - st->onset;
            if (s->min_period <= period && period <= s->max_period) {
                st->periods[st->period_count % s->periods_kept] = (double)period;
                st->period_count += 1;
            }
        }
        st->previous_onset = st->onset;
        st->onset = onset;
        if (st->onset_count < 2) st->onset_count += 1;
    }
}

est_int excitation_forecast_period_samples(const ExcitationForecastSettings *settings,
                                           const ExcitationForecastState *state) {
    const ExcitationForecastSettings *s = settings;
    const ExcitationForecastState *st = state;
    if (st->onset_count == 0) return 0;
    est_int period = st->onset_count < 2 ? s->expected_period : st->onset - st->previous_onset;
    if (period < s->min_period || period > s->max_period) return 0;   /* also: no expected one */
    double mean = mean_period(s, st, period);
    double longest = mean > (double)period ? mean : (double)period;
    if ((double)(st->count - 1 - st->onset) > 2.0 * longest) return 0;   /* the pattern stopped */
    return period;
}

/* What a forecast at any offset needs, worked out once per call. */
typedef struct {
    const ExcitationForecastState *state;
    est_int size;        /* the ring's length */
    int held;            /* no period: every sample ahead is e_n */
    est_int now;         /* n */
    est_int onset;       /* o */
    est_int previous;    /* p */
    est_int next_onset;  /* o_next */
    int scaled;          /* the current pulse's part is scaled by ratio */
    double ratio;        /* e_n / h[p + n - o] */
} ForecastPlan;

static ForecastPlan forecast_plan(const ExcitationForecastSettings *s,
                                  const ExcitationForecastState *st) {
    ForecastPlan plan = {st, history_size(s), 1, 0, 0, 0, 0, 0, 1.0};
    est_int period = excitation_forecast_period_samples(s, st);
    if (period == 0 || st->count == 0) return plan;
    plan.held = 0;
    plan.now = st->count - 1;
    plan.onset = st->onset;
    plan.previous = st->onset_count > 1 ? st->previous_onset : st->onset - period;
    double mean = mean_period(s, st, period);
    double deviation = s->timing_sigmas > 0.0 ? period_deviation(s, st, mean) : 0.0;
    plan.next_onset = plan.onset + round_half_even(mean - s->timing_sigmas * deviation);
    if (plan.next_onset < plan.now + 1) plan.next_onset = plan.now + 1;
    if (s->scale_to_current_pulse && plan.now - plan.onset < period) {
        double reference = st->history[floor_mod(plan.previous + plan.now - plan.onset, plan.size)];
        if (reference > EXCITATION_FORECAST_PULSE_LEVEL
                && st->last > EXCITATION_FORECAST_PULSE_LEVEL) {
            plan.scaled = 1;
            plan.ratio = st->last / reference;
        }
    }
    return plan;
}

/* The forecast at sample offset `offset` from the current sample (the header's h(t)). */
static double forecast_at(const void *context, est_int offset) {
    const ForecastPlan *plan = (const ForecastPlan *)context;
    const ExcitationForecastState *st = plan->state;
    if (plan->held || offset <= 0) return st->last;
    est_int t = plan->now + offset;
    int current = t < plan->next_onset;
    est_int source;
    if (current) {
        source = plan->previous + (t - plan->onset);
        if (source > plan->onset - 1) source = plan->onset - 1;
    } else {
        source = plan->onset + (t - plan->next_onset);
        if (source > plan->now) source = plan->now;
    }
    if (source < plan->now - plan->size + 1) source = plan->now - plan->size + 1;   /* the oldest */
    double sample = st->history[floor_mod(source, plan->size)];
    return plan->scaled && current ? sample * plan->ratio : sample;
}

void excitation_forecast_samples(const ExcitationForecastSettings *settings,
                                 const ExcitationForecastState *state, const est_int *offsets,
                                 est_int count, double *out) {
    ForecastPlan plan = forecast_plan(settings, state);
    for (est_int i = 0; i < count; ++i) out[i] = forecast_at(&plan, offsets[i]);
}

void excitation_forecast_interval_means(const ExcitationForecastSettings *settings,
                                        const ExcitationForecastState *state, est_int start,
                                        const est_int *lengths, est_int count, double *out) {
    ForecastPlan plan = forecast_plan(settings, state);
    est_int offset = start;
    for (est_int i = 0; i < count; ++i) {
        /* numpy's add.reduceat: the first sample, plus the pairwise sum of the rest */
        double sum = forecast_at(&plan, offset)
                     + pairwise_sum(forecast_at, &plan, offset + 1, lengths[i] - 1);
        out[i] = sum / (double)lengths[i];
        offset += lengths[i];
    }
}
