"""The server's side of the signal monitor and the recordings: sources resolved from the
store, the recording's metadata (who, what, how), and a finished recording stored as a
session (docs/design.md, "Signals and recording").

The live process records and saves; this bridge hands it the store's temporary paths and a
watcher thread stores what it saved: the session (source ``record``) and, when the source was
raw, the raw file beside it (``raw_files/<session>.npz``). A recording is ``done`` only once
its session is stored; one that fails or is cancelled leaves nothing. The store is duck-typed
(the live package never imports it).
"""

from __future__ import annotations

import dataclasses
import datetime
import logging
import os
import threading
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from ..errors import LiveError, Refused
from .recording import DEFAULT_RAW_MAX_BYTES

log = logging.getLogger(__name__)

RAW_DIR = "raw_files"  # beside session_files/ in the data directory
POLL_S = 0.2


def raw_path(data_dir: str | os.PathLike[str], session_id: str) -> Path:
    """Where a recorded session's raw signals are kept."""
    return Path(data_dir) / RAW_DIR / f"{session_id}.npz"


@dataclasses.dataclass
class _Stored:
    id: str
    out: dict[str, str]
    state: str = "running"  # running (in the live process), done, failed, cancelled
    session: str | None = None
    error: str | None = None
    by: Mapping[str, Any] | None = None  # who started it: the stored session's audit event


class RecordBridge:
    """Signals and recordings between the store and the live process.

    Args:
        service: the live process (:class:`~.process.LiveProcess`) or a
            :class:`~.service.LiveService`.
        store: sessions in, recorded sessions out.
        summary_of: the store's ``session_summary`` (a session's row).
    """

    def __init__(self, service: Any, store: Any, summary_of: Callable[[Any], dict[str, Any]]):
        self.service = service
        self.store = store
        self.summary_of = summary_of
        self._stored: dict[str, _Stored] = {}
        self._lock = threading.Lock()
        self._watcher: threading.Thread | None = None
        self._stop = threading.Event()

    def stop(self) -> None:
        self._stop.set()
        watcher = self._watcher
        if watcher is not None:
            watcher.join(5)

    # -- sources -----------------------------------------------------------------------------
    def resolve(self, spec: Mapping[str, Any]) -> dict[str, Any]:
        """A request's source checked and resolved to what the live process opens."""
        kind = spec.get("kind")
        if kind == "replay":
            sid = spec.get("session")
            if not sid:
                raise LiveError(422, "source.session: say which stored session to replay")
            self.store.get_session(sid)  # 404 when unknown
            return {"kind": "replay", "session": sid,
                    "session_path": str(self.store.session_path(sid)),
                    "loop": bool(spec.get("loop", False))}
        if kind == "simulator":
            from ..simulate import PRESETS  # the simulator only when asked for

            preset = spec.get("preset") or "amputee-emg"
            if preset not in PRESETS:
                raise LiveError(422, f"source.preset: unknown {preset!r} (one of "
                                     f"{sorted(PRESETS)})")
            return {"kind": "simulator", "preset": preset, "seed": int(spec.get("seed") or 0),
                    "stream_seed": int(spec.get("stream_seed", 0)),
                    "reaction_ticks": spec.get("reaction_ticks"),
                    # The cue is shown as the hand: no error to correct, so these only
                    # describe the recording (null in a request: the plain loop's 0.3 and 0).
                    "correction": float(_given(spec.get("correction"), 0.3)),
                    "integral": float(_given(spec.get("integral"), 0.0))}
        if kind in ("lsl", "lsl-raw"):
            name, stream_type = spec.get("name"), spec.get("type")
            if (name is None) == (stream_type is None):
                raise LiveError(422, "source: give exactly one of name or type for an LSL "
                                     "stream")
            return {"kind": kind, "name": name, "type": stream_type,
                    "timeout_s": float(spec.get("timeout_s", 1.0))}
        raise LiveError(422, f"source.kind: unknown {kind!r} (expected replay, simulator, "
                             "lsl or lsl-raw)")

    # -- the monitor ---------------------------------------------------------------------------
    def start_signals(self, spec: Mapping[str, Any]) -> dict[str, Any]:
        return self.service.signals_start(self.resolve(spec))

    # -- recordings ----------------------------------------------------------------------------
    def start_recording(self, request: Mapping[str, Any], *, clinician: str,
                        by: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Start a cued recording (the API's body as a dict) in the clinician's name; ``by``
        (the store's who-fields, default the clinician's account) is named by the audit
        event of the session it becomes."""
        spec = self.resolve(request["source"])
        settings = {k: request[k] for k in ("trials", "ramp_s", "hold_s", "rest_s", "order",
                                            "source_timeout_s")
                    if request.get(k) is not None}
        if request.get("movements") is not None:
            settings["movements"] = tuple(request["movements"])
        clock = request.get("clock", "real")
        append_to = request.get("append_to")
        base_path = base_channels = None
        if append_to is not None:
            base = self.store.load_session(append_to)  # 404 when unknown
            base_path = str(self.store.session_path(append_to))
            base_channels = {"names": list(base.channel_names or []),
                             "kinds": list(base.channel_kinds)}
        today = datetime.datetime.now(datetime.UTC).date().isoformat()
        meta: dict[str, Any] = {
            "participant": request.get("participant"),
            "clinician": clinician,
            "notes": request.get("notes") or "",
            "date": today,
            "source": {k: v for k, v in spec.items() if k != "session_path"},
            "settings": {**settings, "clock": clock,
                         "movements": list(settings.get("movements", ())) or None},
            "recording": {"started": datetime.datetime.now(datetime.UTC).isoformat(
                timespec="seconds")},
        }
        if spec["kind"] == "simulator":  # the live loop's simulator finds the participant
            meta["generator"] = {"name": "handtune.signals.recording", "preset": spec["preset"],
                                 "seed": spec["seed"]}
        if append_to is not None:
            meta["append_to"] = append_to
        out = {"session": str(self.store.tmp_path(".npz")),
               "raw": str(self.store.tmp_path(".raw.npz"))}
        try:
            state = self.service.record_start(
                spec, settings, clock=clock, out=out, meta=meta,
                exclude=request.get("exclude_channels"), tmp_dir=str(self.store.tmp_dir),
                raw_max_bytes=int(request.get("raw_max_bytes", DEFAULT_RAW_MAX_BYTES)
                                  if request.get("keep_raw", True) else 0),
                append_to=base_path, base_channels=base_channels)
        except BaseException:
            for path in out.values():
                Path(path).unlink(missing_ok=True)
            raise
        with self._lock:
            self._stored[state["id"]] = _Stored(state["id"], out, by=by or {
                "actor": clinician, "user": clinician, "source": "api"})
            self._ensure_watcher()
        return self._merge(state)

    def recording(self, ident: str) -> dict[str, Any]:
        return self._merge(self.service.recording(ident))

    def recordings(self) -> list[dict[str, Any]]:
        return [self._merge(r) for r in self.service.recordings()]

    def command(self, ident: str, name: str) -> dict[str, Any]:
        with self._lock:
            stored = self._stored.get(ident)
        if stored is not None and stored.state == "done" and name == "cancel":
            raise LiveError(409, f"recording {ident}: done, stored as session "
                                 f"{stored.session}; delete the session to undo it")
        return self._merge(self.service.record_command(ident, name))

    def view(self) -> dict[str, Any] | None:
        state = self.service.recording_view()
        return None if state is None else self._merge(state)

    def _merge(self, state: dict[str, Any]) -> dict[str, Any]:
        """The live process's state with the server's: ``done`` (and ``session``) only once
        stored."""
        with self._lock:
            stored = self._stored.get(state["id"])
        out = dict(state)
        child = out["state"]
        out["session"] = None
        if stored is not None and stored.state in ("done", "failed"):
            out["state"], out["session"] = stored.state, stored.session
            if stored.error:
                out["error"] = stored.error
        elif child in ("saving", "saved"):
            out["state"] = "running"
            out["phase"] = "saving"
        elif child not in ("running", "failed", "cancelled"):
            out["state"] = "running"
        return out

    # -- storing -----------------------------------------------------------------------------
    def _ensure_watcher(self) -> None:
        if self._watcher is None or not self._watcher.is_alive():
            self._watcher = threading.Thread(target=self._watch, daemon=True,
                                             name="handtune-record-watch")
            self._watcher.start()

    def _watch(self) -> None:
        while not self._stop.wait(POLL_S):
            with self._lock:
                pending = [s for s in self._stored.values() if s.state == "running"]
            if not pending:
                with self._lock:
                    if not any(s.state == "running" for s in self._stored.values()):
                        self._watcher = None
                        return
                continue
            for stored in pending:
                try:
                    state = self.service.recording(stored.id)["state"]
                except Refused:
                    state = "failed"
                except Exception:
                    log.exception("recording %s: the live process did not answer", stored.id)
                    state = "failed"
                if state == "saved":
                    self._store(stored)
                elif state in ("failed", "cancelled"):
                    stored.state = state
                    self._discard(stored)

    def store_now(self, ident: str) -> None:
        """Store a saved recording at once (tests; the watcher does it otherwise)."""
        with self._lock:
            stored = self._stored[ident]
        if stored.state == "running" and self.service.recording(ident)["state"] == "saved":
            self._store(stored)

    def _store(self, stored: _Stored) -> None:
        from ..session import load_session

        try:
            files = self.service.recording_result(stored.id)
            session = load_session(files["session"])
            notes = session.meta.get("notes") or None
            summary = {**self.summary_of(session), "notes": notes}
            row = self.store.add_session(Path(files["session"]), summary,
                                         original_name=None, source="recorded", session=session,
                                         by=stored.by)
            if files.get("raw"):
                final = raw_path(self.store.data_dir, row["id"])
                final.parent.mkdir(exist_ok=True)
                os.replace(files["raw"], final)
            stored.session, stored.state = row["id"], "done"
        except Exception as exc:
            log.exception("recording %s could not be stored", stored.id)
            stored.state, stored.error = "failed", f"storing: {type(exc).__name__}: {exc}"
        finally:
            self._discard(stored)

    def _discard(self, stored: _Stored) -> None:
        for path in stored.out.values():
            Path(path).unlink(missing_ok=True)


def _given(value: Any, default: float) -> Any:
    """``value``, or ``default`` where the request left it null."""
    return default if value is None else value
