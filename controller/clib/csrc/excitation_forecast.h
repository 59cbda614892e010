/* The periodic excitation forecast: the muscle excitation over the NMPC's horizon from its
 * measured history (Python binding: controller/excitation.py, PeriodicExcitationForecast).
 *
 * Hopping repeats, but not exactly: each hop's period and pulse amplitude vary. The forecast
 * records the measured excitation e (one value per sample, [1]) in a ring, detects each pulse's
 * onset as a rising crossing of the mid level between the recent minimum and maximum (through a
 * band of EXCITATION_FORECAST_CROSSING_BAND x that range, and only where the range exceeds
 * EXCITATION_FORECAST_MIN_PULSE_RANGE: noise on a relaxed muscle is no pulse; the onset is the
 * first sample at or above the band since one below it, so a rise over many samples, a filtered
 * EMG envelope's, is one onset), and keeps the last periods_kept measured periods [samples].
 *
 * With o the last onset, p the one before (or o - P_e with the expected period P_e while only
 * one is known), m and s the mean and the sample standard deviation of the kept periods
 * [samples] (s = the prior CV x m until three are measured), k = timing_sigmas and n the
 * current sample, the next onset is forecast at
 *
 *     o_next = max(o + round(m - k s), n + 1)
 *
 * (the earliest onset the timing uncertainty admits, "any moment now" once that is past;
 * round: half to even), and sample t = n + j ahead is the history sample
 *
 *     h(t) = h[min(p + (t - o), o - 1)]   for t < o_next (the current period: the last period's
 *                                          samples aligned at the current onset, then its rest)
 *     h(t) = h[min(o + (t - o_next), n)]  for t >= o_next (the last pulse, from its forecast onset)
 *
 * (a source older than the ring reads its oldest sample), the current pulse's part scaled by
 * e_n / h[p + n - o] when scale_to_current_pulse is set and both exceed
 * EXCITATION_FORECAST_PULSE_LEVEL (the measured amplitude now over the last period's at the same
 * phase). With k = 0, one period kept and no scaling this is the sample one period earlier: the
 * metronome forecast. Until an onset (and a period, measured or expected) is known, or when the
 * last onset is older than twice the mean period (the pattern stopped), the forecast is the
 * measured excitation held. Offsets <= 0 give the measured excitation e_n.
 *
 * Sums are taken as numpy takes them (pairwise, excitation_forecast.c), so the numbers are the
 * Python implementation's to the bit.
 */
#ifndef EXCITATION_FORECAST_H
#define EXCITATION_FORECAST_H

#include "estimation.h"

/* The longest period the forecast detects [samples] (2 s at 0.5 ms samples); the ring holds
 * twice that plus the current sample. */
#define EXCITATION_FORECAST_MAX_PERIOD_SAMPLES 4000
#define EXCITATION_FORECAST_HISTORY_SIZE (2 * EXCITATION_FORECAST_MAX_PERIOD_SAMPLES + 1)
/* The most measured periods the mean and the deviation are taken over. */
#define EXCITATION_FORECAST_MAX_PERIODS_KEPT 100

/* Amplitudes below this [1] are no pulse to scale by. */
#define EXCITATION_FORECAST_PULSE_LEVEL 0.05
/* The recent range of the excitation must exceed this for a crossing [1]: sensor noise on a
 * relaxed muscle (1 % of the range: about 0.07 peak to peak) is no pulse. */
#define EXCITATION_FORECAST_MIN_PULSE_RANGE 0.1
/* A crossing rises from below level - band to at least level + band, in one sample or over any
 * number, band this fraction of the recent range [1] (noise around the mid level of a slow rise
 * makes one crossing, not several). */
#define EXCITATION_FORECAST_CROSSING_BAND 0.1

typedef struct {
    est_int max_period;        /* longest period detected [samples], 1..MAX_PERIOD_SAMPLES */
    est_int min_period;        /* shortest period detected [samples], 1..max_period */
    est_int expected_period;   /* assumed after the first onset until a period is measured
                                  [samples]; 0: none (the excitation is held) */
    est_int periods_kept;      /* measured periods m and s are taken over, 1..MAX_PERIODS_KEPT */
    double timing_sigmas;      /* k [1] */
    double prior_period_variability;   /* the period's CV until three are measured [1] */
    int scale_to_current_pulse;        /* nonzero: scale the current pulse to its amplitude */
} ExcitationForecastSettings;

typedef struct {
    double history[EXCITATION_FORECAST_HISTORY_SIZE];   /* e of sample i at i mod (2 max + 1) */
    double periods[EXCITATION_FORECAST_MAX_PERIODS_KEPT];   /* ring of measured periods [samples] */
    est_int period_count;   /* periods measured (the ring holds the last periods_kept) */
    est_int count;          /* samples recorded */
    est_int onset_count;    /* onsets seen, at most 2 counted */
    est_int onset;          /* sample number of the last onset (o) */
    est_int previous_onset; /* of the one before */
    double last;            /* e_n, the last recorded (finite) excitation [1] */
    double high;            /* envelope of the recent range: maximum [1] */
    double low;             /* and minimum [1] */
    int armed;              /* below the band since the last crossing */
} ExcitationForecastState;

/* sizeof of the structs, for the host's buffers. */
est_int excitation_forecast_settings_size(void);
est_int excitation_forecast_state_size(void);
/* The #define'd limits, for the host's checks. */
est_int excitation_forecast_max_period_samples(void);
est_int excitation_forecast_max_periods_kept(void);

/* 0 if `state` is one these settings can reach (a restored snapshot is checked before it is
 * used: its indices address the ring), else the number of the first field that is not
 * (excitation_forecast_state_field names it). */
est_int excitation_forecast_state_check(const ExcitationForecastSettings *settings,
                                        const ExcitationForecastState *state);
/* The name of the state field that check number `field` refers to ("" for none). */
const char *excitation_forecast_state_field(est_int field);

/* Forget the history. */
void excitation_forecast_reset(const ExcitationForecastSettings *settings,
                               ExcitationForecastState *state);
/* Add the excitation measured at the current sample [1] (non-finite: the last value held). */
void excitation_forecast_record(const ExcitationForecastSettings *settings,
                                ExcitationForecastState *state, double excitation);
/* The last period [samples]; 0: no valid period now. */
est_int excitation_forecast_period_samples(const ExcitationForecastSettings *settings,
                                           const ExcitationForecastState *state);
/* out[i] = the forecast excitation [1] at sample offset offsets[i] from the current sample,
 * i < count. */
void excitation_forecast_samples(const ExcitationForecastSettings *settings,
                                 const ExcitationForecastState *state, const est_int *offsets,
                                 est_int count, double *out);
/* out[i] = the mean forecast excitation [1] over interval i of lengths[i] >= 1 samples, the
 * intervals consecutive from offset start, i < count (the NMPC's shooting intervals). */
void excitation_forecast_interval_means(const ExcitationForecastSettings *settings,
                                        const ExcitationForecastState *state, est_int start,
                                        const est_int *lengths, est_int count, double *out);

#endif
