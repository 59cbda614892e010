"""Log lines for an event that may repeat at every step: the first in full, then counts.

A 1 kHz FMU whose inputs are unconnected, or whose solver fails, would log thousands of lines a
second if it said so every step, and nothing at all is worse (the host sees status OK and no
word). :class:`RepeatedEvent` logs the first occurrence with its details, then only a count, at
most once per ``interval`` of simulated time; the interval doubles after each count line up to
``max_interval``, so a whole run that fails logs a few lines per event, not one per step.
:meth:`RepeatedEvent.flush` logs the count not yet reported (at fmi2Terminate or fmi2Reset).

The log function is passed to each call, not kept: an FMU instance that held an event holding
its own bound method would be in a reference cycle, and not be freed at fmi2FreeInstance.

Standard library only (it runs inside the FMUs).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable


class RepeatedEvent:
    """Occurrences of one kind of event, logged with a bounded rate.

    Args:
        what: the event in a few words, for the count lines ("implausible inputs").
        interval: simulated time [s] before the first count line.
        max_interval: the longest time between count lines [s].
    """

    def __init__(self, what: str, interval: float = 1.0, max_interval: float = 64.0) -> None:
        self.what = what
        self.first_interval = interval
        self.max_interval = max_interval
        self.reset()

    def reset(self) -> None:
        """Forget every occurrence (a new run)."""
        self.count = 0                 # occurrences so far
        self.reported = 0              # occurrences that a line has covered
        self._since = 0.0              # time of the last line [s]
        self._interval = self.first_interval

    def occurred(self, time: float, detail: Callable[[], str],
                 log: Callable[[str], None]) -> None:
        """One occurrence at ``time`` [s]; ``detail()`` (called only when needed) describes it
        for the first line; ``log`` writes a line (e.g. the slave's ``log_warning``)."""
        self.count += 1
        if self.count == 1:
            log(f"{detail()} (further {self.what} are counted and logged at most every "
                f"{self.first_interval:g} s of simulated time)")
            self.reported, self._since = 1, time
        elif time - self._since >= self._interval:
            self._count_line(time, log)
            self._interval = min(2.0 * self._interval, self.max_interval)

    def flush(self, time: float, log: Callable[[str], None]) -> None:
        """Log the occurrences that no line has covered yet (if any)."""
        if self.count > self.reported:
            self._count_line(time, log)

    def _count_line(self, time: float, log: Callable[[str], None]) -> None:
        log(f"{self.count - self.reported} more {self.what} from t = {self._since:.6g} s "
            f"to t = {time:.6g} s ({self.count} in all)")
        self.reported, self._since = self.count, time


def flush_all(events: Iterable[RepeatedEvent], time: float, log: Callable[[str], None]) -> None:
    """:meth:`RepeatedEvent.flush` of each of ``events`` (at fmi2Terminate)."""
    for event in events:
        event.flush(time, log)


__all__ = ["RepeatedEvent", "flush_all"]
