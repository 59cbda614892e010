"""Argument parsing shared by every command: the one-line parser and the value checkers.

The commands' ``add_parser(subparsers)`` functions use these; :mod:`cosim.cli` builds the parser
tree. A bad option prints one line ``error: ...`` and exits with :data:`EXIT_USAGE`.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable

from cosim.defaults import EXIT_USAGE


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports bad options in one line (its default prints the usage too)."""

    def error(self, message: str):  # noqa: D401 - argparse API
        print(f"error: {self.prog}: {message}", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """Help texts with ``(default: ...)`` appended where an option has a default and its text
    does not state it already."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if (action.default not in (None, False, argparse.SUPPRESS) and "default" not in text
                and action.option_strings):
            text += " (default: %(default)s)"
        return text


def parse_assignment(text: str) -> tuple[str, str]:
    """``NAME=VALUE`` -> (name, value), for options such as ``--set``."""
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"{text!r} is not NAME=VALUE")
    return name.strip(), value.strip()


def number(low: float, high: float, low_inclusive: bool = False,
           unit: str = "") -> Callable[[str], float]:
    """A checker of a finite number in (low, high] (or [low, high])."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        inside = (value >= low if low_inclusive else value > low) and value <= high
        if not (math.isfinite(value) and inside):
            left = "[" if low_inclusive else "("
            raise argparse.ArgumentTypeError(
                f"{text} is out of range (allowed: {left}{low:g}, {high:g}]"
                f"{' ' + unit if unit else ''})")
        return value
    return parse


def whole(low: int, high: int) -> Callable[[str], int]:
    """A checker of a whole number in [low, high]."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{text} is out of range (allowed: {low}..{high})")
        return value
    return parse


def add_sensor_noise_options(parser: argparse.ArgumentParser) -> None:
    """``--sensor-noise FRACTION`` and ``--noise-seed N`` (the commands that run a controller
    build ``cosim.master.noise.MeasurementNoise`` from them)."""
    parser.add_argument("--sensor-noise", metavar="FRACTION", type=number(0, 1, low_inclusive=True),
                        default=0.0,
                        help="white Gaussian noise on every measurement the controller receives, "
                             "sigma = FRACTION x the signal's scale (cosim.master.noise."
                             "SIGNAL_SCALES: 1800 N tendon force, 29 mm MTU length, 0.72 m/s MTU "
                             "velocity, 0.79 activation, 1 excitation, 1000 N actuator force) "
                             "(default 0: none)")
    parser.add_argument("--noise-seed", metavar="N", type=whole(0, 2**32 - 1), default=0,
                        help="seed of the sensor noise (default 0)")


__all__ = ["DefaultsHelpFormatter", "OneLineParser", "add_sensor_noise_options", "number",
           "parse_assignment", "whole"]
