"""The package's own exception types."""

from __future__ import annotations


class FurutaError(Exception):
    """Base class of every error raised by furuta_core."""


class ParameterError(FurutaError, ValueError):
    """A parameter is outside its allowed range; the message names both."""


class InputError(FurutaError, ValueError):
    """A run-time input (state, signal) is not finite or has the wrong shape."""


class SPRError(FurutaError):
    """An observer gain K does not make G(s) of (14) strictly positive real."""


def check_range(name: str, value: float, low: float | None = None, high: float | None = None,
                *, low_open: bool = False, high_open: bool = False) -> float:
    """Return ``value`` as float or raise ParameterError naming ``name`` and the range.

    ``low_open``/``high_open`` make the bound strict (e.g. sigma0 > 0).
    """
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f'{name} must be a number, got {value!r}') from None
    if v != v or v in (float('inf'), float('-inf')):
        raise ParameterError(f'{name} must be finite, got {v}')
    lo_ok = low is None or (v > low if low_open else v >= low)
    hi_ok = high is None or (v < high if high_open else v <= high)
    if not (lo_ok and hi_ok):
        lo = '(-inf' if low is None else ('(' if low_open else '[') + f'{low:g}'
        hi = 'inf)' if high is None else f'{high:g}' + (')' if high_open else ']')
        raise ParameterError(f'{name}={v:g} is outside the allowed range {lo}, {hi}')
    return v


def check_finite(name: str, value: float) -> float:
    """Return ``value`` as float or raise InputError if it is NaN or infinite."""
    v = float(value)
    if v != v or v in (float('inf'), float('-inf')):
        raise InputError(f'{name} must be finite, got {v}')
    return v
