"""Argument checks shared by the library: each raises ``ValueError`` naming the argument, what was
expected and what was given."""

from numbers import Integral, Real
from typing import Optional, Union

import numpy as np


def _describe(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def check_finite_array(name: str, value: object, ndim: Optional[tuple] = None) -> np.ndarray:
    """Return ``value`` as a float64 array, checking it is finite (and has one of ``ndim`` dimensions).

    :param name: the argument's name, for the error message
    :param value: array-like input
    :param ndim: allowed numbers of dimensions (``None``: any)
    :return: the float64 array
    """
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name}: expected an array of numbers, got {_describe(value)}") from error
    if ndim is not None and array.ndim not in ndim:
        allowed = " or ".join(str(n) for n in ndim)
        raise ValueError(f"{name}: expected {allowed} dimensions, got shape {array.shape}")
    bad = ~np.isfinite(array)
    if bad.any():
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name}: expected finite values, got {array[index]} at index {index}")
    return array


def check_positive_array(name: str, value: Union[float, np.ndarray], size: int) -> np.ndarray:
    """Broadcast a positive float or per-dimension array to shape ``(size,)``.

    :param name: the argument's name, for the error message
    :param value: float or array of shape ``(size,)``
    :param size: number of dimensions
    :return: float64 array of shape ``(size,)``
    """
    array = check_per_dimension(name, value, size)
    if (array <= 0).any():
        raise ValueError(f"{name}: expected values > 0, got {_describe(value)}")
    return array


def check_per_dimension(name: str, value: Union[float, np.ndarray], size: int) -> np.ndarray:
    """Broadcast a finite float or per-dimension array to shape ``(size,)``.

    :param name: the argument's name, for the error message
    :param value: float or array of shape ``(size,)``
    :param size: number of dimensions
    :return: float64 array of shape ``(size,)``
    """
    array = check_finite_array(name, value)
    if array.ndim > 1 or (array.ndim == 1 and array.shape[0] != size):
        raise ValueError(f"{name}: expected a float or an array of shape ({size},), got shape {array.shape}")
    return np.broadcast_to(array, (size,)).copy()


def check_positive_int(name: str, value: object, allow_none: bool = False) -> Optional[int]:
    """Check that ``value`` is an integer >= 1 (or ``None`` where allowed).

    :param name: the argument's name, for the error message
    :param value: the value to check
    :param allow_none: whether ``None`` is accepted
    :return: the value as ``int`` (or ``None``)
    """
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, Integral) or value < 1:
        expected = "an integer >= 1" + (" or None" if allow_none else "")
        raise ValueError(f"{name}: expected {expected}, got {_describe(value)}")
    return int(value)


def check_count(name: str, value: object) -> int:
    """Check that ``value`` is an integer >= 0.

    :param name: the argument's name, for the error message
    :param value: the value to check
    :return: the value as ``int``
    """
    if isinstance(value, bool) or not isinstance(value, Integral) or value < 0:
        raise ValueError(f"{name}: expected an integer >= 0, got {_describe(value)}")
    return int(value)


def check_probability(name: str, value: object, low_open: bool = True) -> float:
    """Check that ``value`` is a real number in (0, 1] (or [0, 1] with ``low_open=False``).

    :param name: the argument's name, for the error message
    :param value: the value to check
    :param low_open: whether 0 is excluded
    :return: the value as ``float``
    """
    interval = "(0, 1]" if low_open else "[0, 1]"
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ValueError(f"{name}: expected a number in {interval}, got {_describe(value)}")
    number = float(value)
    if not (0.0 < number <= 1.0 if low_open else 0.0 <= number <= 1.0):
        raise ValueError(f"{name}: expected a number in {interval}, got {number}")
    return number


def check_non_negative(name: str, value: object) -> float:
    """Check that ``value`` is a finite real number >= 0.

    :param name: the argument's name, for the error message
    :param value: the value to check
    :return: the value as ``float``
    """
    if isinstance(value, bool) or not isinstance(value, Real) or not np.isfinite(float(value)) or float(value) < 0:
        raise ValueError(f"{name}: expected a finite number >= 0, got {_describe(value)}")
    return float(value)


def check_positive(name: str, value: object) -> float:
    """Check that ``value`` is a finite real number > 0.

    :param name: the argument's name, for the error message
    :param value: the value to check
    :return: the value as ``float``
    """
    if isinstance(value, bool) or not isinstance(value, Real) or not np.isfinite(float(value)) or float(value) <= 0:
        raise ValueError(f"{name}: expected a finite number > 0, got {_describe(value)}")
    return float(value)
