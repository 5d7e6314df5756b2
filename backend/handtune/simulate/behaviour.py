"""How a simulated participant behaves online, with visual feedback of the hand: the
hand-matching task of George et al., "Intuitive Neuromyoelectric Control of a Dexterous
Bionic Arm Using a Modified Kalman Filter", sec. 2.10 (docs/simulator.md has every value's
source and the calibration against the paper's Fig. 8).

:class:`Behaviour` holds the parameters, :class:`Controller` the per-tick state machine that
turns what the participant sees (the target and the hand, ``reaction`` ticks late) into what
they intend (the 6-DOF intent that drives :class:`~.participant.ParticipantStream`). Per DOF:

1. **Plan.** When the seen target jumps (by more than ``step`` on a DOF), the participant
   decides (``decision_s``, drawn per movement), then plans a minimum-jerk movement of
   ``ramp_s`` from the effort they exert now to ``target / g``, ``g`` their internal model of
   the hand's gain in that direction, with a lead of ``lead_s`` on the ramp (the inverse of
   the hand's sluggishness: a pulse, then the step). A target that moves in small steps (a
   cue being mimicked) is tracked: the goal follows it, nothing is re-planned.
2. **Correct.** After the planned movement (``ramp_s + gate_s``), they integrate what they
   see of the error, ``e += integral * dt * w * (T - c)_band / g``: crossover-like, the rate
   divided by the gain they believe the hand has (a more sensitive hand, gentler
   corrections), an intermittent dead band of ``band`` (no correction while the hand is
   that close), weight ``w`` 1 on the target's DOFs and ``attend`` on the others. When the
   hand does not move at all although the target is away from rest (a threshold's dead
   zone) the rate is ``push`` times higher. The error they act on is predicted by an
   internal model of the hand (share ``predict``; a Smith predictor, Miall, Weir, Wolpert
   & Stein 1993): the hand is believed to follow ``g`` times their effort with a lag of
   ``hand_tau_s``; what it does beyond that (noise, co-activation, a wrong gain) is seen
   ``reaction`` ticks late, the effort not yet visible is predicted now. Without it the
   loop's 0.6-0.9 s of delay left the correction ringing at ~1.5 rad/s (issue 24).
3. **Learn.** At the end of each hold they compare what the hand did with the effort that did
   it (means over the hold after ``ramp_s + settle_s``) and move their gain model toward the
   observed gain by ``learn`` (that direction) and ``learn * generalise`` (all others).
4. **Noise.** Effort = plan + correction, times (1 + slow drift + motor noise + tremor): a
   slow AR(1) drift (``drift_sd``, ``drift_tau_s``), signal-dependent motor noise (AR(1),
   ``motor_sd``, ``motor_tau_s``) and physiological tremor (``tremor_sd`` at 8-12 Hz); plus,
   on the DOFs the target does not move, a co-activation drawn per movement (``spill_sd``
   times a unit normal, times the planned effort's largest magnitude).

Optionally (``learn_onset`` > 0; off as calibrated, docs/simulator.md "Causes 2 and 3") the
participant also learns where the hand starts to move (a threshold's dead zone): the internal
model's effort when the hand is first seen to leave rest; they then plan ``onset + target /
g``, jump across the believed dead zone at a movement's start and predict the hand with it.

``wobble`` and ``involuntary`` are the shares of the preset's slow multiplicative and
additive fluctuations (``Preset.wobble_sd``, ``Preset.involuntary_sd``: open-loop mimicry
without feedback) that remain in the feature stream online; the drift and motor noise above
replace the rest. On the DOFs the target moves the involuntary share is
``involuntary_moved``: the voluntary drive and its own noise (drift, motor noise) replace a
relaxed muscle's fluctuating tone there; the other DOFs keep it (what makes the plain
filter's other DOFs "not stationary", Fig. 2C). All random draws come from the participant's behaviour stream (seed
purpose 3), so a run is reproducible.

:meth:`Behaviour.proportional` is the old closed loop (intent = T + correction (T - c) + e),
kept for participants without a behaviour model.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

_NOISE_BLOCK = 256  # ticks of behaviour noise drawn at a time


@dataclasses.dataclass(frozen=True)
class Behaviour:
    """Parameters of a participant in the closed-loop task (times in s, rates per s)."""

    reaction_s: float | None = None  # perception delay; None: the participant's lag_samples
    decision_s: tuple[float, float] = (0.2, 0.15)  # extra time to start a movement: mean, sd
    ramp_s: float = 0.5  # planned movement time toward a new target
    lead_s: float = 0.3  # lead on the planned ramp (inverse of the hand's lag)
    correction: float = 0.0  # proportional correction on the seen error (per unit gain)
    integral: float = 2.0  # integral correction rate (1/s, per unit gain)
    gate_s: float = 0.3  # integral correction starts this long after the planned movement
    band: float = 0.02  # intermittent dead band on the seen error
    attend: float = 0.5  # weight of the corrections on DOFs the target does not move
    push: float = 3.0  # correction rate multiplier while the hand does not move at all
    still: float = 0.02  # |seen command| below which the hand "does not move"
    learn: float = 0.6  # trial-by-trial learning rate of the gain model (that direction)
    generalise: float = 0.2  # share of that learning applied to the other directions
    settle_s: float = 1.0  # the learning uses the hold from ramp_s + settle_s on
    gain_range: tuple[float, float] = (0.3, 3.0)  # believed gains are kept in this range
    step: float = 0.2  # a seen target change above this (any DOF) is a new movement
    effort_limit: float = 1.5  # |intent| is clipped here (an extra effort saturates)
    integral_limit: float = 1.0  # |integral correction| is clipped here
    drift_sd: float = 0.05  # slow drift of effort during a hold (multiplicative sd)
    drift_tau_s: float = 3.0
    motor_sd: float = 0.03  # signal-dependent motor noise (multiplicative sd)
    motor_tau_s: float = 0.1
    tremor_sd: float = 0.01  # physiological tremor (multiplicative amplitude)
    tremor_hz: tuple[float, float] = (8.0, 12.0)  # its frequency, per participant
    spill_sd: float = 0.45  # per-trial co-activation of the DOFs not moved, per unit effort
    wobble: float = 0.0  # share of the preset's slow feature wobble that remains online
    involuntary: float = 1.0  # share of the preset's slow involuntary activity online
    involuntary_moved: float | None = 0.0  # that share on the DOFs moved (None: the same)
    predict: float = 1.0  # share of the internal model's prediction in the seen error
    hand_tau_s: float = 0.45  # the hand's lag in that internal model
    learn_onset: float = 0.0  # learning rate of a believed dead zone (0: none; tried 0.6)
    onset_limit: float = 0.5  # believed dead zones stay below this effort
    onset_floor: float = 0.05  # a smaller dead zone goes unnoticed

    @classmethod
    def proportional(cls, correction: float = 0.3, integral: float = 0.0,
                     reaction_s: float | None = None) -> Behaviour:
        """The old closed loop: intent = T + correction (T - c) + e, e += integral dt (T - c),
        e reset whenever the target changes; no plan, learning, dead band or noise."""
        return cls(
            reaction_s=reaction_s, ramp_s=0.0, lead_s=0.0, correction=correction,
            integral=integral, decision_s=(0.0, 0.0), gate_s=0.0, band=0.0, attend=1.0,
            push=1.0, learn=0.0, step=0.0,
            drift_sd=0.0, motor_sd=0.0, tremor_sd=0.0, spill_sd=0.0, wobble=1.0,
            involuntary=1.0, involuntary_moved=None, predict=0.0,
        )

    def replace(self, **changes: Any) -> Behaviour:
        return dataclasses.replace(self, **changes)


def _min_jerk(u: float) -> tuple[float, float]:
    """Minimum-jerk profile s(u) and its derivative ds/du, u clipped to [0, 1]."""
    if u >= 1.0:
        return 1.0, 0.0
    if u <= 0.0:
        return 0.0, 0.0
    return u**3 * (10.0 - 15.0 * u + 6.0 * u * u), 30.0 * u * u * (1.0 - u) ** 2


class Controller:
    """The participant's visuomotor loop for ``n`` DOFs (see the module docstring).

    Args:
        behaviour: the parameters.
        n: number of DOFs (the decoder's, in its order).
        reaction: perception delay in ticks.
        rate_hz: tick rate.
        rng: the behaviour's random stream.

    Attributes (read-only views for tests and plots): ``gain`` (n, 2) the believed gain per
    DOF and direction [pos, neg]; ``target`` (n,) the target pursued (as seen); ``effort``
    (n,) the planned and corrected effort, before noise and co-activation; ``intent`` (n,)
    the last intent returned.
    """

    def __init__(self, behaviour: Behaviour, n: int, reaction: int, rate_hz: float,
                 rng: np.random.Generator):
        b = self.behaviour = behaviour
        self.n, self.reaction, self.dt = int(n), int(reaction), 1.0 / float(rate_hz)
        if self.reaction < 0:
            raise ValueError(f"reaction: expected >= 0 ticks, got {reaction}")
        self._rng = rng
        # What was seen, a ring of reaction + 1 ticks: [target, command, internal model].
        self._ring = np.zeros((self.reaction + 1, 3, self.n))
        self._model = np.zeros(self.n)  # effort through the believed hand's lag
        self._slot = 0
        self.gain = np.ones((self.n, 2))
        self.onset = np.zeros((self.n, 2))  # believed effort at which the hand starts moving
        self._onset_seen = np.full(self.n, np.nan)  # this movement's observation of it
        self._onset_open = False  # still looking for where this movement's hand starts
        self._jump: np.ndarray | None = None  # the planned jump across the dead zone
        self.target = np.zeros(self.n)
        self._target_key = self.target.tobytes()
        self.effort = np.zeros(self.n)
        self.intent = np.zeros(self.n)
        self._start = np.zeros(self.n)
        self._goal = np.zeros(self.n)
        self._integral = np.zeros(self.n)
        self._spill = np.zeros(self.n)
        self._spill_unit = np.zeros(self.n)
        self._inverse = (np.ones(self.n), np.ones(self.n))  # per error sign [>= 0, < 0]
        self._rate = (np.zeros(self.n), np.zeros(self.n))
        self._moved = np.zeros(self.n, dtype=bool)
        self._tau = 1e9  # time since the seen target changed (negative: still deciding)
        self._correcting = b.ramp_s + b.gate_s  # the integral correction starts here
        self._pushing = self._correcting + self.reaction * self.dt  # ... and the push here
        self._settled = b.ramp_s + b.settle_s  # the learning sums start here
        self._sum_effort = np.zeros(self.n)
        self._sum_command = np.zeros(self.n)
        self._n_sum = 0
        # Effort noise: [drift, motor] AR(1) states, kicks drawn in blocks already scaled.
        rho = np.exp(-self.dt / np.array([b.drift_tau_s, b.motor_tau_s]))
        self._rho = rho[:, None]
        self._kick = (np.sqrt(1.0 - rho**2) * [b.drift_sd, b.motor_sd])[:, None]
        self._noisy = b.drift_sd > 0 or b.motor_sd > 0 or b.tremor_sd > 0
        self._ar = np.zeros((2, self.n))
        self._ar[0] = rng.standard_normal(self.n) * b.drift_sd  # the drift starts stationary
        self._kicks = np.zeros((0, 2, self.n))
        self._k = 0
        w = 2 * np.pi * rng.uniform(*b.tremor_hz) * self.dt
        self._tremor = b.tremor_sd * np.exp(1j * rng.uniform(0.0, 2 * np.pi, self.n))
        self._turn = np.exp(1j * w)

    # -- what the participant does each tick ---------------------------------------------------
    def step(self, target: np.ndarray, command: np.ndarray) -> np.ndarray:
        """(n,) target shown and command the hand shows now -> (n,) intent now."""
        b, dt = self.behaviour, self.dt
        ring = self._ring
        ring[self._slot, 0] = target
        ring[self._slot, 1] = command
        if b.predict:  # the internal model of the hand, on the effort exerted so far
            self._model += dt / b.hand_tau_s * (self.effort - self._model)
            ring[self._slot, 2] = self._model
        self._slot = (self._slot + 1) % len(ring)
        seen_target, seen, modelled = ring[self._slot]  # the oldest: `reaction` ticks late
        if seen_target.tobytes() != self._target_key:
            if np.max(np.abs(seen_target - self.target)) > b.step:
                self._new_target(seen_target.copy())
            else:  # a moving cue (a ramp, a mimicked hand): tracked, not re-planned
                self._track(seen_target.copy())
        tau = self._tau = self._tau + dt
        if tau >= b.ramp_s:
            plan = self._goal
        elif tau < 0.0:
            plan = self._start
        else:
            s, ds = _min_jerk(tau / b.ramp_s)
            plan = self._start + (self._goal - self._start) * (s + b.lead_s / b.ramp_s * ds)
            if self._jump is not None:  # from rest across the believed dead zone at once
                plan = np.where(s > 0.0, plan + self._jump * (1.0 - s), plan)
        if self._onset_open:
            self._observe_onset(tau, seen, modelled)
        error = self.target - seen
        if b.predict:
            # A Smith predictor (Miall, Weir, Wolpert & Stein 1993): what the hand does beyond
            # the internal model (noise, co-activation, a wrong gain, a dead zone) is seen
            # late; the rest of the error is the effort not yet visible, predicted now.
            if b.learn_onset:  # a believed dead zone: the gain beyond it, per direction
                disturbance = seen - self._believed_hand(modelled)
                predicted = self.target - disturbance - self._believed_hand(plan + self._integral)
            else:
                g = np.where(self.effort >= 0, self.gain[:, 0], self.gain[:, 1])
                disturbance = seen - g * modelled
                predicted = self.target - disturbance - g * (plan + self._integral)
            error = (1.0 - b.predict) * error + b.predict * predicted
        if b.band > 0:
            error -= np.minimum(np.maximum(error, -b.band), b.band)
        if tau >= self._correcting and b.integral > 0:
            rate = np.where(error >= 0.0, self._rate[0], self._rate[1])
            if b.push != 1.0 and tau >= self._pushing:
                rate = np.where(self._moved & (np.abs(seen) < b.still), b.push * rate, rate)
            integral = self._integral + rate * error
            self._integral = np.minimum(np.maximum(integral, -b.integral_limit),
                                        b.integral_limit)
        effort = plan + self._integral
        if b.correction:
            effort = effort + b.correction * self._per_gain(error) * error
        self.effort = effort
        if tau >= self._settled:
            self._sum_effort += effort
            self._sum_command += seen
            self._n_sum += 1
        intent = effort * (1.0 + self._noise()) if self._noisy else effort
        if b.spill_sd:
            intent = intent + self._spill
        self.intent = np.minimum(np.maximum(intent, -b.effort_limit), b.effort_limit)
        return self.intent

    # -- internals ------------------------------------------------------------------------------
    def _believed(self, direction: np.ndarray) -> np.ndarray:
        return np.where(direction >= 0, self.gain[:, 0], self.gain[:, 1])

    def _believed_hand(self, effort: np.ndarray) -> np.ndarray:
        """What the internal model says the hand shows for ``effort``: the believed gain
        beyond the believed dead zone of each direction."""
        onset = np.where(effort >= 0, self.onset[:, 0], self.onset[:, 1])
        return self._believed(effort) * np.sign(effort) * np.maximum(np.abs(effort) - onset, 0.0)

    def _observe_onset(self, tau: float, seen: np.ndarray, modelled: np.ndarray) -> None:
        """The first time this movement's hand is seen to leave rest on a target DOF, the
        internal model's effort then, less what the believed gain needs to show that much,
        is where the hand starts to move (0 if it moved before the participant did)."""
        sign = np.sign(self.target)
        moving = self._moved & np.isnan(self._onset_seen) & (seen * sign > self.behaviour.still)
        if moving.any():
            beyond = self.behaviour.still / self._believed(self.target)
            level = (np.maximum(modelled * sign - beyond, 0.0) if tau >= 0.0
                     else np.zeros(self.n))
            self._onset_seen = np.where(moving, level, self._onset_seen)
        if not np.isnan(self._onset_seen[self._moved]).any():
            self._onset_open = False

    def _per_gain(self, error: np.ndarray) -> np.ndarray:
        """Attention / the believed gain of the direction each DOF is driven in."""
        return np.where(error >= 0.0, self._inverse[0], self._inverse[1])

    def _new_target(self, target: np.ndarray) -> None:
        b = self.behaviour
        if b.learn_onset > 0:
            self._learn_onset()
        if b.learn > 0 and self._n_sum:
            self._learn(self._sum_effort / self._n_sum, self._sum_command / self._n_sum)
        self._sum_effort[:] = 0.0
        self._sum_command[:] = 0.0
        self._n_sum = 0
        self._start = self.effort.copy()  # from the effort exerted now, correction included
        self._integral = np.zeros(self.n)
        mean, sd = b.decision_s
        self._tau = -max(mean + sd * self._rng.standard_normal(), 0.0) if (mean or sd) else 0.0
        if b.spill_sd:
            self._spill_unit = self._rng.normal(0.0, b.spill_sd, self.n)
        self._aim(target)
        self._onset_seen = np.full(self.n, np.nan)
        self._onset_open = b.learn_onset > 0 and bool(np.any(target))

    def _track(self, target: np.ndarray) -> None:
        """A small change of the seen target: the goal follows it (same movement)."""
        if self.behaviour.spill_sd and not self._moved.any():  # a movement from rest
            self._spill_unit = self._rng.normal(0.0, self.behaviour.spill_sd, self.n)
        self._aim(target)

    def _aim(self, target: np.ndarray) -> None:
        b = self.behaviour
        sign = np.sign(target)
        onset = np.where(target >= 0, self.onset[:, 0], self.onset[:, 1]) * sign
        self._goal = onset + target / self._believed(target)
        # The inverse model from rest: the effort jumps to the believed dead zone's edge, then
        # the hand's share follows the planned ramp (a DOF already moving just ramps).
        from_rest = (sign != 0) & (self._start * sign <= 0.0)
        self._jump = np.where(from_rest, onset, 0.0) if np.any(onset[from_rest]) else None
        self.target, self._target_key = target, target.tobytes()
        # Correction rates per error sign: a target's DOFs in the target's direction (a
        # gentler correction where the hand is believed more sensitive), the others in the
        # direction the error asks for, weighted by the attention they get.
        self._moved = moved = target != 0
        weight = np.where(moved, 1.0, b.attend)
        pos = np.where(moved, self._believed(target), self.gain[:, 0])
        neg = np.where(moved, self._believed(target), self.gain[:, 1])
        self._inverse = (weight / pos, weight / neg)
        self._rate = (b.integral * self.dt * self._inverse[0],
                      b.integral * self.dt * self._inverse[1])
        if b.spill_sd:  # co-activation of the DOFs not moved, in proportion to the effort
            self._spill = np.where(moved, 0.0, self._spill_unit) * np.max(np.abs(self._goal))

    def _learn(self, effort: np.ndarray, command: np.ndarray) -> None:
        """Trial-by-trial update of the gain model from the hold just ended."""
        b = self.behaviour
        for d in np.flatnonzero(self.target):
            sign = np.sign(self.target[d])
            j = 0 if sign > 0 else 1
            beyond = (effort[d] - sign * self.onset[d, j]) * sign  # effort past the dead zone
            if beyond <= 0.05:
                continue  # too little effort along the target to tell a gain
            observed = float(np.clip(command[d] * sign / beyond, *b.gain_range))
            own = self.gain[d, j]
            self.gain += b.learn * b.generalise * (observed - self.gain)
            self.gain[d, j] = own + b.learn * (observed - own)
        np.clip(self.gain, *b.gain_range, out=self.gain)

    def _learn_onset(self) -> None:
        """Trial-by-trial update of the believed dead zone from the movement just ended."""
        b = self.behaviour
        for d in np.flatnonzero(self.target * np.isfinite(self._onset_seen)):
            j = 0 if self.target[d] > 0 else 1
            observed = min(float(self._onset_seen[d]), b.onset_limit)
            if observed < b.onset_floor:
                observed = 0.0  # too small to tell from the loop's own lag
            own = self.onset[d, j]
            # Generalised as the gain is: a slope believed beyond a dead zone needs that zone.
            self.onset += b.learn_onset * b.generalise * (observed - self.onset)
            self.onset[d, j] = own + b.learn_onset * (observed - own)
        self._onset_seen = np.full(self.n, np.nan)

    def _noise(self) -> np.ndarray:
        """This tick's multiplicative effort noise: drift + motor noise + tremor."""
        if self._k >= len(self._kicks):
            self._kicks = self._rng.standard_normal((_NOISE_BLOCK, 2, self.n)) * self._kick
            self._k = 0
        ar = self._ar = self._rho * self._ar + self._kicks[self._k]
        self._k += 1
        self._tremor = self._tremor * self._turn
        return ar[0] + ar[1] + self._tremor.imag


# The participants of each preset online (docs/simulator.md, "Calibration and results"): one
# behaviour, calibrated with amputee-emg and amputee-neural against Fig. 8; intact-semg shares
# it uncalibrated.
ONLINE_BEHAVIOURS: dict[str, Behaviour] = {
    "amputee-emg": Behaviour(),
    "amputee-neural": Behaviour(),
    "intact-semg": Behaviour(),
}
