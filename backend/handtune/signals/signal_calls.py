"""The signal monitor's and the recordings' calls of :class:`~.service.LiveService`
(:class:`SignalCalls`) and their forwarding by :class:`~.process.LiveProcess`
(:class:`SignalProcessCalls`) (docs/design.md, "Signals and recording"). The server asks the
live process, which owns the viser hand; the live process hands the work to the acquisition
process (:mod:`.acquisition_process`), so that neither a request nor the acquisition can
starve the loop. Arguments and answers are plain picklable values.

A real-clock recording shows its cue on the viser hand, so it and the live loop exclude each
other: a recording refuses to start while the loop drives the hand, and the loop while a
recording runs (409).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

from ..errors import LiveError, Refused
from .recording import DEFAULT_RAW_MAX_BYTES, RecordingConfig

#: The names :class:`~.process.LiveProcess` forwards to the live process.
SIGNAL_CALLS = frozenset({
    "signals_start", "signals_stop", "signals_status", "signals_levels", "signals_traces",
    "signals_exclude", "record_start", "recording", "recordings", "recording_result",
    "record_command", "recording_view", "recording_busy",
})


@contextlib.contextmanager
def _as_live_errors() -> Iterator[None]:
    try:
        yield
    except LiveError:
        raise
    except Refused as exc:
        raise LiveError(exc.status, str(exc)) from None


class SignalCalls:
    """Mixed into :class:`~.service.LiveService` (which has ``viewer``, ``window`` and the
    running loop)."""

    viewer: Any
    window: float
    _signals: Any = None

    @property
    def signals(self) -> Any:
        """The :class:`~.acquisition.SignalService`, in a process of its own
        (:class:`~.acquisition_process.AcquisitionProcess`, started on first use) so that its
        work never holds this process's interpreter lock; the cue it sends back is shown on
        this process's viewer."""
        if self._signals is None:
            from .acquisition_process import AcquisitionProcess

            self._signals = AcquisitionProcess(self.viewer, window=self.window)
        return self._signals

    def signals_start(self, spec: Mapping[str, Any]) -> dict[str, Any]:
        with _as_live_errors():
            return self.signals.start(spec)

    def signals_stop(self) -> dict[str, Any]:
        with _as_live_errors():
            return self.signals.stop()

    def signals_status(self) -> dict[str, Any]:
        return self.signals.status()

    def signals_levels(self) -> dict[str, Any]:
        return self.signals.levels()

    def signals_traces(self, channels: Sequence[int], seconds: float,
                       max_points: int) -> dict[str, Any]:
        with _as_live_errors():
            return self.signals.traces(channels, seconds, max_points)

    def signals_exclude(self, names: Sequence[str], excluded: bool = True) -> dict[str, Any]:
        with _as_live_errors():
            return self.signals.exclude(names, excluded)

    def record_start(self, spec: Mapping[str, Any], settings: Mapping[str, Any], *,
                     clock: str, out: Mapping[str, str], meta: Mapping[str, Any],
                     exclude: Sequence[str] | None, tmp_dir: str,
                     raw_max_bytes: int = DEFAULT_RAW_MAX_BYTES,
                     append_to: str | None = None,
                     base_channels: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Start a cued recording (``settings``: :class:`RecordingConfig`'s fields)."""
        if clock == "real":
            opening = getattr(self, "_opening", None)
            if opening is not None:  # that start would drive the hand over the cue
                raise LiveError(409, f"record: a live start is opening its source ({opening}); "
                                     "wait for it, or stop (POST /api/live/stop), first")
            running = getattr(self, "running_decoder", None)
            if running is not None:
                raise LiveError(409, f"record: decoder {running} drives the hand; stop the "
                                     "live loop (POST /api/live/stop) before recording")
        try:
            config = RecordingConfig(**settings)
        except (TypeError, ValueError) as exc:
            raise LiveError(422, str(exc)) from None
        with _as_live_errors():
            return self.signals.record(spec, config, clock=clock, out=out, meta=meta,
                                       exclude=exclude, raw_max_bytes=raw_max_bytes,
                                       tmp_dir=tmp_dir, append_to=append_to,
                                       base_channels=base_channels)

    def recording(self, ident: str) -> dict[str, Any]:
        with _as_live_errors():
            return self.signals.recording(ident)

    def recordings(self) -> list[dict[str, Any]]:
        return self.signals.recordings()

    def recording_result(self, ident: str) -> dict[str, Any]:
        with _as_live_errors():
            return self.signals.recording_result(ident)

    def record_command(self, ident: str, name: str) -> dict[str, Any]:
        with _as_live_errors():
            return self.signals.command(ident, name)

    def recording_view(self) -> dict[str, Any] | None:
        return self.signals.live_view()

    def recording_busy(self) -> str | None:
        """The real-clock recording that owns the hand, or None."""
        return None if self._signals is None else self._signals.busy()

    def shutdown_signals(self) -> None:
        if self._signals is not None:
            self._signals.shutdown()


class SignalProcessCalls:
    """Mixed into :class:`~.process.LiveProcess`: the same calls, through its pipe."""

    def _call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        raise NotImplementedError

    def signals_start(self, spec: Mapping[str, Any]) -> dict[str, Any]:
        return self._call("signals_start", dict(spec))

    def signals_stop(self) -> dict[str, Any]:
        return self._call("signals_stop")

    def signals_status(self) -> dict[str, Any]:
        return self._call("signals_status")

    def signals_levels(self) -> dict[str, Any]:
        return self._call("signals_levels")

    def signals_traces(self, channels: Sequence[int], seconds: float,
                       max_points: int) -> dict[str, Any]:
        return self._call("signals_traces", list(channels), seconds, max_points)

    def signals_exclude(self, names: Sequence[str], excluded: bool = True) -> dict[str, Any]:
        return self._call("signals_exclude", list(names), excluded)

    def record_start(self, spec: Mapping[str, Any], settings: Mapping[str, Any],
                     **kwargs: Any) -> dict[str, Any]:
        return self._call("record_start", dict(spec), dict(settings), **kwargs)

    def recording(self, ident: str) -> dict[str, Any]:
        return self._call("recording", ident)

    def recordings(self) -> list[dict[str, Any]]:
        return self._call("recordings")

    def recording_result(self, ident: str) -> dict[str, Any]:
        return self._call("recording_result", ident)

    def record_command(self, ident: str, name: str) -> dict[str, Any]:
        return self._call("record_command", ident, name)

    def recording_view(self) -> dict[str, Any] | None:
        return self._call("recording_view")

    def recording_busy(self) -> str | None:
        return self._call("recording_busy")
