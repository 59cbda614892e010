"""The hop-to-hop peak feedback (controller/clib/csrc/hop_peak_feedback.h) in a closed loop: a
virtual subject whose every hop peaks above the threshold without it (about 30 s; the rule's
unit tests are tests/test_peak_feedback.py, the C mutation driver's fast selection)."""

from __future__ import annotations


def test_the_robust_nmpc_unlearns_a_bias_that_repeats_every_hop(monkeypatch):
    """A virtual subject of the TUNE population (seed 7, subject 8: IIa fibres, a 27 ms lag
    the controller is not told, 0.5 % sensor noise, regular hops): once the identified lag's
    NMPC takes over, every hop peaks about 8 % above the threshold without the peak feedback;
    with it the margin brings hops 7-9 back within [0.97, 1.03] x the threshold, without
    harm."""
    from controller.configurations import variants
    from controller.nmpc import simulate_closed_loop
    from cosim.studies import figures
    from cosim.studies.figures import RunRecord
    from cosim.studies.population import run as population
    from cosim.studies.population.subjects import draw_subject

    options = population.PopulationOptions(subjects=10, seed=7, sensor_noise=0.005,
                                           actuator_lag_max=0.03, hops=10)
    subject = draw_subject(7, 8, 0.03)
    pulses = population.pulses_of(subject, options)
    duration = population.duration_of(pulses, options.hops)
    unassisted = figures.peak_after_first_hop(
        RunRecord.of_trajectory(simulate_closed_loop(None, duration, subject.plant, pulses)))
    threshold = round(0.85 * unassisted, 1)
    with_estimation = variants.with_estimation
    peaks = {}
    for feedback in (False, True):
        monkeypatch.setattr(variants, "with_estimation",
                            lambda *a, on=feedback, **k: with_estimation(
                                *a, **{**k, "peak_feedback": on}))
        controller = population.robust_controller(subject, threshold, 1000.0)
        assert (controller.peak_feedback is not None) == feedback
        try:
            record = population.closed_loop(controller, subject, pulses, duration, threshold,
                                            options)
        finally:
            controller.close()
        peaks[feedback] = figures.hop_peaks(record)[0] / threshold
    assert peaks[False][7:].min() > 1.06, peaks[False]
    assert 0.97 <= peaks[True][7:].min() and peaks[True][7:].max() <= 1.03, peaks[True]
    assert peaks[True].max() * threshold < unassisted, peaks[True]     # no harm
