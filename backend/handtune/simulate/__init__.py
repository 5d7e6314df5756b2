"""Synthetic participants: cued training sessions, live feature streams and raw signals.

A participant mimics the cued paradigm of George et al., "Intuitive Neuromyoelectric Control
of a Dexterous Bionic Arm Using a Modified Kalman Filter" (sections 2.4-2.5): 13 movements
(the six DOFs' two directions and one combination) in blocks of N trials, each a 0.7 s ramp
away from rest, a hold (5 s, 2 s or 0.1 s), a 0.7 s return and a rest. The participant follows
the cue late (a reaction lag drawn once per participant) with a trial-to-trial effort and
timing variability. Their intent drives a muscle model seen by 32 EMG electrodes and 192
neural electrodes; features are computed analytically at 30 Hz.

On top of the cue-following behaviour, each DOF direction's activity wobbles slowly (an
AR(1) multiplicative fluctuation) and picks up rectified involuntary activity, and each trial
co-activates the unintended DOFs a little: a Kalman filter decodes such a participant well
but with visible cross-talk, which thresholds remove (the paper's point).

Modules, one concept each:

- :mod:`.presets`: kinds of participant (:class:`Preset`, :data:`PRESETS`) and their seeding.
- :mod:`.participant`: :class:`Participant` (identity and feature model) and its live
  :class:`ParticipantStream`; :mod:`.noise` and :mod:`.exact` hold the random streams and the
  exact-arithmetic grids that make the live and the batch path bit-identical.
- :mod:`.behaviour`: how a participant acts online, with visual feedback of the hand
  (:class:`Behaviour`, the per-tick :class:`Controller`, the presets'
  :data:`ONLINE_BEHAVIOURS`; docs/simulator.md): what :class:`handtune.live.SimulatorSource`
  runs.
- :mod:`.mimic`: how a participant mimics a cue in a training session, in batch
  (:meth:`Participant.respond`) and frame by frame (:class:`~.mimic.CueFollower`: a recording,
  an LSL participant): one model, the same draws. :mod:`.stream`: the live feature stream.
- :mod:`.paradigm`: the cue (:func:`cue_trajectory`, minimum-jerk trials; its phases are
  :data:`handtune.movements.TRAINING`, the one set of defaults).
- :mod:`.session`: :func:`simulate_session`; :mod:`.cohort`: :func:`simulate_cohort`.
- :mod:`.raw`: 1 kHz EMG and spike trains (:func:`simulate_raw`, :func:`save_raw`).

The movement vocabulary (labels, :data:`MOVEMENTS_13`, :data:`MOVEMENTS_16`) is the domain's,
:mod:`handtune.movements`; it is re-exported here.
"""

from __future__ import annotations

from ..movements import MOVEMENTS_13, MOVEMENTS_16, movement_label, movement_target
from ..session import DOF_NAMES, Session
from .behaviour import ONLINE_BEHAVIOURS, Behaviour, Controller
from .cohort import parse_cohort, simulate_cohort
from .paradigm import RAMP_S, cue_trajectory
from .participant import SMOOTH_FRAMES, Participant, ParticipantStream
from .presets import PRESETS, RATE_HZ, Preset
from .raw import save_raw, simulate_raw
from .session import simulate_session

__all__ = [
    "DOF_NAMES",
    "MOVEMENTS_13",
    "MOVEMENTS_16",
    "ONLINE_BEHAVIOURS",
    "PRESETS",
    "RAMP_S",
    "RATE_HZ",
    "SMOOTH_FRAMES",
    "Behaviour",
    "Controller",
    "Participant",
    "ParticipantStream",
    "Preset",
    "Session",
    "cue_trajectory",
    "movement_label",
    "movement_target",
    "parse_cohort",
    "save_raw",
    "simulate_cohort",
    "simulate_raw",
    "simulate_session",
]
