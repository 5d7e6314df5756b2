"""One tick from a frame to the command that leaves the loop (docs/design.md, "Live", steps
2-5, and "Safety rules"): the safety rules classify the frame, the decoder steps, the output
stages modify and control, the rules hold, ramp or soft-start, the guard makes it finite.

numpy only, and the one place this decision is made: :class:`~handtune.live.LiveLoop` runs
it on every slot, :class:`handtune.runtime.Runtime` (the decoder at home) on every frame, so
both give the same command for the same frames, bit for bit.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import numpy as np

from .control import LiveParams
from .safety import BAD_FRAMES, Safety, Verdict
from .stages import OutputStages

log = logging.getLogger(__name__)


class TickPipeline:
    """The per-tick state after the source: the decoder's stepper, the safety rules, the
    output stages, the last raw state and command, and the soft start after a resume.
    Owned by one thread (the loop's).

    Args:
        stepper: a :class:`~handtune.decoder.step.DecoderStepper` (``step``, ``set_gains``).
        safety: the loop's :class:`~handtune.live.safety.Safety`.
        n_dofs: D.
        dt: the tick period in seconds (control integrates over it).
    """

    def __init__(self, stepper: Any, safety: Safety, n_dofs: int, dt: float):
        self.stepper = stepper
        self.safety = safety
        self.dt = float(dt)
        self.stages = OutputStages(n_dofs)  # modify, stages, control
        self.raw = np.zeros(n_dofs)
        self.command = np.zeros(n_dofs)
        self.soft_start = False  # after a resume: commands ramp from rest to the decoder's
        self._n_dofs = n_dofs
        self._applied: LiveParams | None = None

    def read(self, read: Callable[[], Any]) -> tuple[Verdict, np.ndarray | None]:
        """Classify what ``read()`` returns; a source that raises is a silent tick, counted."""
        try:
            return self.safety.check(read())
        except Exception:
            log.debug("live source read failed", exc_info=True)
            return self.safety.source_error()

    def step(self, frame: Any, params: LiveParams,
             stopping: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`advance` with ``frame`` classified here (None: nothing arrived)."""
        verdict, checked = self.safety.check(frame)
        return self.advance(verdict, checked, params, stopping)

    def advance(self, verdict: Verdict, frame: np.ndarray | None, params: LiveParams,
                stopping: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(raw state, output, command) of one tick, each (D,); ``stopping`` ramps to rest."""
        safety = self.safety
        if params is not self._applied:
            self.stepper.set_gains(params.gains)  # a gain change only moves the state bound
            self._applied = params
        raw, output = self.raw, np.zeros(self._n_dofs)
        if safety.take_resume():  # the clinician resumed after a fault: ramp back from rest
            self.soft_start = True
        if verdict is Verdict.OK:
            raw = self.stepper.step(frame)
            output, wanted = self.stages.step(raw, self.command, params, self.dt,
                                              getattr(self.stepper, "inputs", None))
        elif verdict is Verdict.SILENT or (verdict in BAD_FRAMES and safety.holds()):
            wanted = self.command  # hold: the hand stays still
        else:  # stalled, or bad frames for longer than the hold
            wanted = safety.ramp(self.command)
        if stopping or safety.fault is not None:
            command = safety.ramp(self.command)  # to rest, and stay there
        elif self.soft_start:
            command, arrived = safety.limit_rate(self.command, wanted)
            self.soft_start = not arrived
        else:
            command = wanted
        command = safety.guard(command)
        command.flags.writeable = False  # sources see it as feedback; nobody may change it
        self.raw, self.command = raw, command
        return raw, output, command
