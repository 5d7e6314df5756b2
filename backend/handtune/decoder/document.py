"""Reading a decoder document (docs/formats.md, "Decoder file"): every field checked by type
and range before it becomes a number the decoder runs on, each error naming the field (no 500
from an imported NaN, a huge integer or a nested list where a matrix belongs)."""

from __future__ import annotations

from typing import Any

import numpy as np

from . import stages as registry

MAX_MAGNITUDE = 1e15  # of any stored number: features are uV or Hz, their covariances squared
MAX_INDEX = 2**62  # trial and channel indices (SQLite's and numpy's integers hold them)


def checked_stages(stages: Any, n_dofs: int) -> dict[str, Any] | None:
    """Tuned stages in their JSON form (``{name: [value per DOF]}``, names of the registry's
    tunable stages), each value checked by its stage; None stays None."""
    if stages is None:
        return None
    tunable = registry.tunable_names()
    if not isinstance(stages, dict) or not set(stages) <= set(tunable):
        raise ValueError(f"stages: expected an object with {' and/or '.join(tunable)}")
    out: dict[str, Any] = {}
    for name in tunable:
        values = stages.get(name)
        if values is None:
            continue
        stage = registry.get(name)
        if not isinstance(values, list) or len(values) != n_dofs:
            raise ValueError(f"stages: {name}: expected a list of {n_dofs} values")
        try:
            parsed = [stage.parse(v) for v in values]
        except ValueError as exc:
            raise ValueError(f"stages: {name}: {exc}") from None
        out[name] = stage.to_json(stage.to_array(parsed))
    return out


def finite(value: Any, low: float, high: float) -> bool:
    """A JSON number (not a bool) in [low, high]; a Python int of any size is fine to test."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return low <= float(value) <= high
    except OverflowError:
        return False


class Document:
    """Typed reads of a decoder document's fields; each error names the field."""

    def __init__(self, data: dict[str, Any], prefix: str = ""):
        self._data, self._prefix = data, prefix

    def _fail(self, key: str, problem: str) -> ValueError:
        return ValueError(f"decoder: {self._prefix}{key}: {problem}")

    def get(self, key: str, *default: Any) -> Any:
        if key in self._data:
            return self._data[key]
        if default:
            return default[0]
        raise self._fail(key, "missing")

    def integer(self, key: str, low: int = 0, high: int = MAX_INDEX) -> int:
        value = self.get(key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self._fail(key, f"expected an integer, got {str(value)[:40]!r}")
        if not low <= value <= high:
            raise self._fail(key, f"{str(value)[:40]} is outside [{low}, {high}]")
        return value

    def number(self, key: str, low: float, high: float) -> float:
        value = self.get(key)
        if not finite(value, -np.inf, np.inf) or not np.isfinite(float(value)):
            raise self._fail(key, f"expected a finite number, got {str(value)[:40]!r}")
        if not low <= float(value) <= high:
            raise self._fail(key, f"{value} is outside [{low}, {high}]")
        return float(value)

    def integers(self, key: str, high: int | None = None, empty_ok: bool = True) -> np.ndarray:
        """Distinct non-negative integers (below ``high``)."""
        values = self.get(key)
        if not isinstance(values, list) or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in values
        ):
            raise self._fail(key, "expected a list of integers")
        if not values and not empty_ok:
            raise self._fail(key, "empty")
        high = MAX_INDEX if high is None else high
        if any(v < 0 or v >= high for v in values):
            raise self._fail(key, f"values must be in [0, {high})")
        if len(set(values)) != len(values):
            raise self._fail(key, "repeated values")
        return np.asarray(values, dtype=np.int64)

    def names(self, key: str, unique: bool = True,
              allowed: tuple[str, ...] | None = None) -> tuple[str, ...]:
        values = self.get(key)
        if not isinstance(values, list) or not values or not all(
            isinstance(v, str) and v for v in values
        ):
            raise self._fail(key, "expected a non-empty list of names")
        if unique and len(set(values)) != len(values):
            raise self._fail(key, "repeated names")
        if allowed is not None and not set(values) <= set(allowed):
            raise self._fail(key, f"unknown {sorted(set(values) - set(allowed))}, "
                                  f"expected {list(allowed)}")
        return tuple(values)

    def array(self, key: str, shape: tuple[int, ...]) -> np.ndarray:
        value = self.get(key)
        try:
            array = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            raise self._fail(key, f"expected a {shape} array of numbers") from None
        if array.shape != shape:
            raise self._fail(key, f"shape {array.shape}, expected {shape}")
        if not np.all(np.isfinite(array)):
            raise self._fail(key, f"{int(np.sum(~np.isfinite(array)))} non-finite values")
        if np.any(np.abs(array) > MAX_MAGNITUDE):
            raise self._fail(key, f"values beyond +-{MAX_MAGNITUDE:g}")
        return array

    def flags(self, key: str, shape: tuple[int, ...]) -> np.ndarray:
        value = self.get(key)
        array = np.asarray(value, dtype=object)
        if array.shape != shape or not all(isinstance(v, bool) for v in array.flat):
            raise self._fail(key, f"expected a {shape} array of true/false")
        return array.astype(bool)
