"""The two-sided closed-loop check of a test that names the control goal.

A test that says "keeps the goal" asserts both sides of it:

- **held**: the worst peak after hop 1 is at most :data:`GOAL_TOLERANCE` x the threshold
  (the studies' definition, :mod:`cosim.studies.figures`);
- **not more than the case needs**: that peak is at least :data:`NEEDED_FRACTION` x what the
  case needs, the threshold where the unassisted peak is above it, else the unassisted peak
  (nothing to shave). A controller that over-assists off its own model (holds 1350 N at a
  1500 N threshold) passes the first side and fails this one.

Where a case is known to be held further under (a plant the inner model cannot see, pinned by
its measured figure so that it does not get worse), the test passes its own ``floor`` and says
why. Where the peak cannot tell (the assisted peak sits near the unassisted one), the test
bounds the impulse instead (:func:`assert_impulse_at_most`).
"""

from __future__ import annotations

import math

from cosim.studies.figures import GOAL_TOLERANCE

#: The peak a controller must leave, as a fraction of what the case needs (see the module).
NEEDED_FRACTION = 0.97


def needed_peak(threshold: float, unassisted_worst_peak: float | None) -> float:
    """The peak the case needs [N]: the threshold, or the unassisted worst peak after hop 1
    where that is below it (``None``: the threshold)."""
    if unassisted_worst_peak is None or math.isnan(unassisted_worst_peak):
        return threshold
    return min(threshold, unassisted_worst_peak)


def assert_goal_held_without_over_assisting(worst_peak: float, threshold: float,
                                            unassisted_worst_peak: float | None = None, *,
                                            floor: float = NEEDED_FRACTION,
                                            detail: object = None) -> None:
    """Assert ``floor`` x :func:`needed_peak` <= ``worst_peak`` <= GOAL_TOLERANCE x ``threshold``
    (forces [N]; ``detail`` goes into the failure message, e.g. the hop peaks)."""
    ceiling = GOAL_TOLERANCE * threshold
    assert worst_peak <= ceiling, (
        f"goal missed: worst peak {worst_peak:.1f} N > {GOAL_TOLERANCE:g} x {threshold:.1f} N "
        f"({detail})")
    needed = needed_peak(threshold, unassisted_worst_peak)
    assert worst_peak >= floor * needed, (
        f"over-assists: worst peak {worst_peak:.1f} N < {floor:g} x {needed:.1f} N needed "
        f"(threshold {threshold:.1f} N, unassisted {unassisted_worst_peak}; {detail})")


def assert_impulse_at_most(impulse: float, bound: float, *, detail: object = None) -> None:
    """Assert the assistance's impulse [N s] is at most ``bound`` [N s] (a measured figure with
    its margin, or the oracle's / the predictive PD's where they hold the same case)."""
    assert impulse <= bound, f"over-assists: impulse {impulse:.2f} N s > {bound:.2f} N s ({detail})"


__all__ = ["NEEDED_FRACTION", "assert_goal_held_without_over_assisting", "assert_impulse_at_most",
           "needed_peak"]
