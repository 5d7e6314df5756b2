"""Live decoding: one real-time loop, source -> decoder -> modify -> control -> sinks
(docs/design.md, "Live"), and the hand-matching task.

The loop (:class:`LiveLoop`) ticks at the decoder's rate on a drift-free deadline schedule in
its own thread; parameters change by swapping an immutable :class:`LiveParams` snapshot, so a
threshold or gain change shows on the next tick without retraining. Sources
(:mod:`handtune.signals.sources`): a session replay, a closed-loop simulated participant, an
LSL inlet. Sinks
(:mod:`.sinks`): WebSocket fan-out, an LSL outlet of the commands, the viser hand. FastAPI and
viser are imported only by the API and the viewer sink's caller.
"""

from typing import TYPE_CHECKING

from ..lazy import lazy_names

# Loaded on first use: ``handtune.runtime`` imports the per-tick modules (safety, control,
# stages, pipeline) with nothing but numpy, which importing this package must not spoil.
_LAZY = {name: module for module, names in (
    (".bridge", "LiveBridge"),
    ("..clock", "RealClock VirtualClock"),
    (".control", "MODES POSITION VELOCITY LiveParams control_step"),
    (".loop", "LiveLoop LoopStats LoopStatus Plan"),
    (".safety", "FaultCounts Safety SafetyConfig Verdict"),
    ("..errors", "LiveError"),
    (".service", "LiveService"),
    (".sinks", "Broadcaster LslCommandOutlet Recorder ViewerSink"),
    ("..signals.sources", "LslSource ReplaySource SimulatorSource SourceError movement_programme"),
    (".task", "TaskConfig TaskPlan TaskRun cross_lag make_plan score_task"),
    (".tick", "Feedback Tick"),
) for name in names.split()}

if TYPE_CHECKING:
    from ..clock import RealClock, VirtualClock
    from ..errors import LiveError
    from ..signals.sources import (
        LslSource,
        ReplaySource,
        SimulatorSource,
        SourceError,
        movement_programme,
    )
    from .bridge import LiveBridge
    from .control import MODES, POSITION, VELOCITY, LiveParams, control_step
    from .loop import LiveLoop, LoopStats, LoopStatus, Plan
    from .safety import FaultCounts, Safety, SafetyConfig, Verdict
    from .service import LiveService
    from .sinks import Broadcaster, LslCommandOutlet, Recorder, ViewerSink
    from .task import TaskConfig, TaskPlan, TaskRun, cross_lag, make_plan, score_task
    from .tick import Feedback, Tick


__getattr__ = lazy_names(__name__, _LAZY)


__all__ = [
    "MODES",
    "POSITION",
    "VELOCITY",
    "Broadcaster",
    "FaultCounts",
    "Feedback",
    "LiveBridge",
    "LiveError",
    "LiveLoop",
    "LiveParams",
    "LiveService",
    "LoopStats",
    "LoopStatus",
    "LslCommandOutlet",
    "LslSource",
    "Plan",
    "RealClock",
    "Recorder",
    "ReplaySource",
    "Safety",
    "SafetyConfig",
    "SimulatorSource",
    "SourceError",
    "TaskConfig",
    "TaskPlan",
    "TaskRun",
    "Tick",
    "Verdict",
    "ViewerSink",
    "VirtualClock",
    "control_step",
    "cross_lag",
    "make_plan",
    "movement_programme",
    "score_task",
]
