"""The values ``vtol-gcs``'s options and arguments take (argparse types): each refuses a bad one with the reason,
before anything is sent (exit 2)."""

from __future__ import annotations

import argparse
import math

from ground.acm_file import FLIGHT_PATH_LIMIT_DEG
from ground.acm_messages import MAX_EFFECT_TIME_S
from plumbing.float32 import FLOAT32_MAX
from ground.cli import integer_option
from plumbing.ports import MAX_INSTANCE

__all__ = ["finite", "positive", "nonnegative", "effect_time", "flight_path_deg", "param_name", "param_set_value",
           "port", "instance"]


def finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number (got {text!r})") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number (got {text!r})")
    return value


def positive(text: str) -> float:
    value = finite(text)
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"expected a number > 0 (got {text!r})")
    return value


def nonnegative(text: str) -> float:
    value = finite(text)
    if value < 0.0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0 (got {text!r})")
    return value


def effect_time(text: str) -> float:
    """An effect time in FCS seconds: 0 (at once) up to what a time_boot_ms carries."""
    value = nonnegative(text)
    if value > MAX_EFFECT_TIME_S:
        raise argparse.ArgumentTypeError(f"expected at most {MAX_EFFECT_TIME_S} s (the FCS's time since boot is a "
                                         f"32-bit count of milliseconds; got {text!r})")
    return value


def flight_path_deg(text: str) -> float:
    """A flight-path angle in degrees, within an ACM file's limit (beyond it: the same path with a negative V)."""
    value = finite(text)
    if not abs(value) <= FLIGHT_PATH_LIMIT_DEG:
        raise argparse.ArgumentTypeError(f"expected an angle in [-{FLIGHT_PATH_LIMIT_DEG:g}, {FLIGHT_PATH_LIMIT_DEG:g}]"
                                         f" deg (to fly backwards give a negative --v; got {text!r})")
    return value


def param_name(text: str) -> str:
    """A parameter's name as PARAM_* messages carry it: 1..16 ASCII characters."""
    if not 0 < len(text) <= 16 or not text.isascii():
        raise argparse.ArgumentTypeError(f"expected a parameter name of 1..16 ASCII characters (got {text!r})")
    return text


def param_set_value(text: str) -> float:
    """A parameter value: PARAM_SET carries it as a 32-bit float."""
    value = finite(text)
    if abs(value) > FLOAT32_MAX:
        raise argparse.ArgumentTypeError(f"expected a number within +-{FLOAT32_MAX:.7g} (PARAM_SET carries a 32-bit "
                                         f"float; got {text!r})")
    return value


port = integer_option("--port", 1, 65535)


instance = integer_option("--instance", 0, MAX_INSTANCE)
