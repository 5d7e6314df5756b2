"""The decoder at home: a verified unit turned into the live loop's own per-tick objects.

Nothing is re-derived here. The stepper is :class:`~handtune.decoder.step.DecoderStepper` on
the export's gain sequence and transitions (exactly the arrays the server's loop steps with),
the parameters go through :func:`~handtune.params.params_from_dicts` and
:meth:`~handtune.live.control.LiveParams.from_params` as the live bridge sends them, and each
frame through :class:`~handtune.live.pipeline.TickPipeline` with the loop's
:class:`~handtune.live.safety.Safety`. So ``Runtime.step`` gives the live loop's command for
the same frames, safety rules included, bit for bit (tests/test_runtime_replay.py).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..decoder import stages as registry
from ..decoder.gate import MovementGate
from ..decoder.step import DecoderStepper, SteppedFilter, provided_inputs
from ..live.control import LiveParams
from ..live.pipeline import TickPipeline
from ..live.safety import FaultCounts, Safety, SafetyConfig
from ..params import ParamsError, params_from_dicts
from .ed25519 import public_keys_from_pem
from .unit import UnitError, read_unit

__all__ = ["Runtime", "UnitDecoder", "load_keys", "read_unit_file"]


def load_keys(path: str | os.PathLike[str]) -> list[bytes]:
    """The trusted public keys in a PEM file (one, or several after rotations)."""
    path = Path(path)
    try:
        text = path.read_bytes()
    except OSError as exc:
        raise UnitError(f"{path}: cannot read the public key ({exc.strerror})") from None
    try:
        return public_keys_from_pem(text, str(path))
    except ValueError as exc:
        raise UnitError(str(exc)) from None


def read_unit_file(path: str | os.PathLike[str], keys: bytes | Sequence[bytes]) -> dict[str, Any]:
    """The verified content of the unit file at ``path`` (see :func:`.unit.read_unit`)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise UnitError(f"{path}: cannot read the unit ({exc.strerror})") from None
    return read_unit(data, keys, str(path))


class _Fields:
    """Typed reads of the content; every error names the key path."""

    def __init__(self, data: Any, where: str):
        if not isinstance(data, dict):
            raise UnitError(f"{where}: expected an object")
        self.data, self.where = data, where

    def get(self, key: str) -> Any:
        if key not in self.data:
            raise UnitError(f"{self.where}.{key}: missing")
        return self.data[key]

    def sub(self, key: str) -> _Fields:
        return _Fields(self.get(key), f"{self.where}.{key}")

    def array(self, key: str, shape: tuple[int | None, ...], dtype: type = np.float64,
              nullable: bool = False) -> Any:
        value = self.get(key)
        if value is None and nullable:
            return None
        try:
            array = np.asarray(value, dtype=dtype)
        except (TypeError, ValueError, OverflowError):
            raise UnitError(f"{self.where}.{key}: expected an array of numbers") from None
        if array.ndim != len(shape) or any(s is not None and s != n
                                           for s, n in zip(shape, array.shape, strict=True)):
            want = tuple("n" if s is None else s for s in shape)
            raise UnitError(f"{self.where}.{key}: shape {array.shape}, expected {want}")
        if array.dtype.kind == "f" and not np.all(np.isfinite(array)):
            raise UnitError(f"{self.where}.{key}: non-finite values")
        return array


@dataclasses.dataclass(frozen=True, eq=False)
class UnitDecoder:
    """A unit's decoder as :class:`~handtune.live.LiveLoop` reads a stored one (``channels_``,
    ``baseline_``, ``input_range_``, ``kf_``, ``gains_``, ``dof_names_``, ``rate_hz_``,
    ``stepper()``), with nothing fitted: ``kf_`` steps the export's own gain sequence."""

    channels_: np.ndarray
    baseline_: np.ndarray
    input_range_: np.ndarray | None
    kf_: SteppedFilter
    gains_: np.ndarray
    dof_names_: tuple[str, ...]
    rate_hz_: float
    gate_: MovementGate | None = None

    def stepper(self) -> DecoderStepper:
        return DecoderStepper(self)


class Runtime:
    """One decoder from a verified unit, stepped one feature frame at a time.

    Args:
        content: the verified content (:func:`read_unit_file`); use :meth:`load` for a file.

    Attributes: ``info`` (decoder, version, approval, export, audit), ``dof_names``,
    ``rate_hz``, ``n_channels``, ``raw`` and ``output`` of the last step.
    """

    def __init__(self, content: dict[str, Any]):
        root = _Fields(content, "content")
        decoder, safety = root.sub("decoder"), root.sub("safety")
        dof_names = decoder.get("dof_names")
        if not isinstance(dof_names, list) or not dof_names or not all(
                isinstance(n, str) for n in dof_names):
            raise UnitError("content.decoder.dof_names: expected a list of names")
        d = len(dof_names)
        baseline = decoder.array("baseline", (None,))
        c = len(baseline)
        channels = decoder.array("channels", (None,), np.int64)
        if len(channels) == 0 or channels.min() < 0 or channels.max() >= c:
            raise UnitError(f"content.decoder.channels: expected indices in [0, {c})")
        k = len(channels)
        gains = decoder.array("gains", (None, d, k))
        transitions = decoder.array("transitions", (len(gains), d, d))
        rate_hz = decoder.get("rate_hz")
        if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)) or not (
                0 < rate_hz <= 1e6):
            raise UnitError(f"content.decoder.rate_hz: expected a positive number, got {rate_hz!r}")
        input_range = safety.array("input_range", (c, 2), nullable=True)
        try:
            gate = (None if decoder.data.get("gate") is None
                    else MovementGate.from_dict(decoder.data["gate"], k, d))
        except ValueError as exc:
            raise UnitError(f"content.{exc}") from None
        rules = {f.name: safety.get(f.name) for f in dataclasses.fields(SafetyConfig)}
        params = root.sub("parameters")
        try:
            config = SafetyConfig(**rules)
            stored = params_from_dicts(params.get("version"), params.get("dofs"), dof_names)
            self.params = LiveParams.from_params(stored, top_speed=params.get("top_speed"))
        except ParamsError as exc:
            raise UnitError(f"content.parameters.{exc}") from None
        except (TypeError, ValueError) as exc:
            raise UnitError(f"content: {exc}") from None
        self.info = {key: content.get(key) for key in ("approval", "export", "audit")}
        self.info["decoder"] = decoder.get("id")
        self.info["version"] = stored.version
        self.dof_names = tuple(dof_names)
        self.rate_hz = float(rate_hz)
        self.n_channels = c
        # The decoder as LiveLoop sees a stored one; the loop's own objects, built as it
        # builds them.
        self.decoder = UnitDecoder(channels, baseline, input_range, SteppedFilter(gains, transitions),
                                   self.params.gains, self.dof_names, self.rate_hz, gate)
        self._safety = Safety(c, 1.0 / self.rate_hz, config, watched=channels,
                              input_range=None if input_range is None else input_range[channels])
        self.safety_config = config
        try:
            registry.check_inputs(self.params.stages, provided_inputs(self.decoder))
        except ValueError as exc:
            raise UnitError(f"content.parameters: {exc}") from None
        self._pipeline = TickPipeline(self.decoder.stepper(), self._safety, d, 1.0 / self.rate_hz)
        self.raw = np.zeros(d)
        self.output = np.zeros(d)

    @classmethod
    def load(cls, path: str | os.PathLike[str],
             key: str | os.PathLike[str] | bytes | Sequence[bytes]) -> Runtime:
        """Verify the unit at ``path`` against ``key`` (a PEM file's path, or raw public key
        bytes) and build its runtime; :class:`~.unit.UnitError` refuses it."""
        keys = key if isinstance(key, (bytes, list, tuple)) else load_keys(key)  # type: ignore[arg-type]
        return cls(read_unit_file(path, keys))

    def step(self, features: Any) -> np.ndarray:
        """One tick: a (C,) feature frame (None: nothing arrived this tick; anything else
        that is not C finite, plausible numbers is a bad frame) -> the (D,) command, as the
        live loop's safety rules let it out."""
        self.raw, self.output, command = self._pipeline.step(features, self.params)
        return command

    def stop_step(self) -> np.ndarray:
        """One tick of stopping: the command ramps to rest (call until it is all 0)."""
        self.raw, self.output, command = self._pipeline.step(None, self.params, stopping=True)
        return command

    @property
    def command(self) -> np.ndarray:
        return self._pipeline.command

    @property
    def fault(self) -> str | None:
        """Why the commands are held at rest (bad frames kept coming), or None."""
        return self._safety.fault

    def resume(self) -> bool:
        """Clear a latched fault (the commands then ramp back from rest)."""
        return self._safety.request_resume()

    def counts(self) -> FaultCounts:
        return self._safety.counts()

    def live_loop(self, source: Any, *, sinks: Sequence[Any] = (), clock: Any = None,
                  priority: int | None = 10) -> Any:
        """The unit run by a real :class:`~handtune.live.LiveLoop` (its schedule, dropped and
        late slots, stop ramp), e.g. on LSL (``python -m handtune.runtime``). Its own state:
        independent of :meth:`step`."""
        from ..live.loop import LiveLoop

        return LiveLoop(self.decoder, source, self.params, sinks=sinks, clock=clock,
                        safety=self.safety_config, priority=priority)

