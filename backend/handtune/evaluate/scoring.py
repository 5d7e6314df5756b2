"""Cached decoding and scoring of one trained decoder on a set of scored trials.

Everything the optimiser evaluates many times is prepared once here: the lag-aligned cue, the
scored trial windows, the selected baseline-subtracted observations and their Kalman drive
``K_t z_t``, and the filter state for a given set of gains. Thresholds act on a cached state
only; a gain moves a state bound (docs/design.md, "Output modification"), which
:class:`ColumnRecursion` re-runs for one DOF as a scalar clipped recursion.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping

import numpy as np
from scipy.signal import lfilter

from ..decoder import Decoder, modify, state_bounds
from ..decoder import stages as registry
from ..decoder.step import provided_inputs
from ..session import Session
from .metrics import HOLD_WINDOW, Scores, score_output, window_rmse

_STATE_CACHE_SIZE = 8


def require_own_session(decoder: Decoder, session: Session) -> None:
    """ValueError unless ``session`` is the one the decoder trained on (as far as its
    fingerprint tells; decoders from older files have none): only that session has held-out
    trials."""
    own = getattr(decoder, "session_fingerprint_", None)
    if own is not None and own != session.fingerprint():
        raise ValueError(
            "session: not the one this decoder was trained on, so it has no held-out test "
            "trials; pass the trials to score explicitly"
        )


def default_test_trials(decoder: Decoder, session: Session) -> np.ndarray:
    """The trials the decoder did not train on; all trials when it trained on every one.
    Only the decoder's own session has such trials (:func:`require_own_session`)."""
    require_own_session(decoder, session)
    test = np.setdiff1d(np.arange(session.n_trials), decoder.train_trials_)
    return test.astype(np.int64) if len(test) else np.arange(session.n_trials, dtype=np.int64)


class DecoderInputs(Mapping[str, np.ndarray]):
    """A decoder's per-sample inputs to the output stages over ``features``, each decoded on
    first read (a scorer whose stages read none never pays for the gate's activity)."""

    def __init__(self, decoder: Decoder, features: np.ndarray):
        self._decoder, self._features = decoder, features
        self._names = provided_inputs(decoder)
        self._values: dict[str, np.ndarray] = {}

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self._names:
            raise KeyError(name)
        if name not in self._values:  # "activity" is the only input a decoder provides
            self._values[name] = self._decoder.activity(self._features)
        return self._values[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)


class TrialScorer:
    """Decode a session once and score outputs on chosen trials cheaply.

    Args:
        decoder: a fitted :class:`~handtune.decoder.Decoder`.
        session: the raw (unaligned) session the decoder belongs to; it is aligned with
            ``decoder.lag_`` here.
        trials: trial indices to score; None means :func:`default_test_trials`.
        window: hold-duration window (±, in output units).

    Attributes: ``aligned`` (the aligned session), ``trials`` (N,), ``bounds`` (N, 2) cue
    windows, ``intended`` (N, D) bool, ``cue_windows`` (L, D) the cue at the concatenated
    window samples ``window_index`` (L,), ``window_trial`` (L,) the position in ``trials`` of
    each window sample, ``inputs`` the decoder's inputs to the output stages
    (:class:`DecoderInputs`).
    """

    def __init__(
        self,
        decoder: Decoder,
        session: Session,
        trials: np.ndarray | None = None,
        *,
        window: float = HOLD_WINDOW,
    ):
        if not hasattr(decoder, "kf_"):
            raise RuntimeError("Decoder is not fitted: call fit() first")
        if tuple(decoder.dof_names_) != tuple(session.dof_names):
            raise ValueError(
                f"session DOFs {session.dof_names} do not match the decoder's {decoder.dof_names_}"
            )
        if session.n_channels != len(decoder.baseline_):
            raise ValueError(
                f"session has {session.n_channels} channels, the decoder expects "
                f"{len(decoder.baseline_)}"
            )
        self.decoder = decoder
        self.window = float(window)
        self.session = session  # the raw session (a scorer of other trials is made from it)
        self.aligned = session.aligned(decoder.lag_)
        trials = default_test_trials(decoder, session) if trials is None else trials
        trials = np.unique(np.asarray(trials, dtype=np.int64))
        if len(trials) and (trials.min() < 0 or trials.max() >= session.n_trials):
            raise ValueError(f"trials: expected indices in [0, {session.n_trials})")
        # Alignment drops only trailing trials whose window moved past the end.
        self.trials = trials[trials < self.aligned.n_trials]
        if len(self.trials) == 0:
            raise ValueError("no trials to score")
        self.bounds = self.aligned.trial_bounds[self.trials]
        self.intended = self.aligned.intended()[self.trials]
        lengths = self.bounds[:, 1] - self.bounds[:, 0]
        self.window_index = np.concatenate([np.arange(a, b) for a, b in self.bounds])
        self._starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        self._lengths = lengths.astype(np.float64)
        self.window_trial = np.repeat(np.arange(len(self.trials)), lengths)
        self.cue_windows = self.aligned.kinematics[self.window_index]
        self.observations = decoder.observations(session.features)
        # What output stages read beside the state: the gate's activity, decoded on first read.
        self.inputs: Mapping[str, np.ndarray] = DecoderInputs(decoder, session.features)
        self._drive = decoder.kf_.drive(self.observations)
        self._head = min(len(decoder.kf_.gains_), len(self.observations))
        self._states: dict[bytes, np.ndarray] = {}

    @property
    def n_dofs(self) -> int:
        return self.aligned.n_dofs

    # -- decoding ---------------------------------------------------------------------------
    def state(self, gains: np.ndarray) -> np.ndarray:
        """(T, D) filter state with the state bounds of ``gains`` (a real, full decode;
        cached per gains). Read-only."""
        gains = np.asarray(gains, dtype=np.float64)
        key = gains.tobytes()
        if key not in self._states:
            if len(self._states) >= _STATE_CACHE_SIZE:
                self._states.pop(next(iter(self._states)))
            state = self.decoder.kf_.decode(self.observations, *state_bounds(gains))
            state.flags.writeable = False
            self._states[key] = state
        return self._states[key]

    def column_recursion(self, dof: int, reference: np.ndarray) -> ColumnRecursion:
        """One DOF's state recursion with the other DOFs' states held at ``reference`` (T, D),
        ready to be re-run for any bounds of that DOF (:class:`ColumnRecursion`).

        Exact when the other DOFs do not respond to this DOF's change (they do, weakly,
        through the off-diagonal terms of (I - K H) A); with ``reference`` decoded at the same
        bounds it reproduces ``reference[:, dof]`` to 1e-12.
        """
        transitions = self.decoder.kf_.transitions_
        n_samples, head = len(self._drive), self._head
        v = self._drive[:, dof].copy()
        rows = transitions[:head, dof, :].copy()
        rows[:, dof] = 0.0
        if head > 1:
            v[1:head] += np.einsum("tj,tj->t", rows[1:head], reference[: head - 1])
        row = transitions[-1, dof, :].copy()
        row[dof] = 0.0
        if n_samples > head:
            v[head:] += reference[head - 1 : n_samples - 1] @ row
        return ColumnRecursion(transitions[:head, dof, dof], float(transitions[-1, dof, dof]), v)

    def column_state(
        self, dof: int, lower: float, upper: float, reference: np.ndarray
    ) -> np.ndarray:
        """(T,) state of one DOF re-run with its own bounds [lower, upper], the other DOFs'
        states held at ``reference``; see :meth:`column_recursion`."""
        return self.column_recursion(dof, reference).run(lower, upper)

    # -- scoring ----------------------------------------------------------------------------
    def rmse(self, windows: np.ndarray) -> np.ndarray:
        """(N, D) per-trial RMSE of outputs given at the window samples, ``windows`` (L, D)."""
        return window_rmse(windows - self.cue_windows, self._starts)

    def column_rmse(self, windows: np.ndarray, dof: int) -> np.ndarray:
        """(N,) per-trial RMSE of one DOF's output given at the window samples (L,)."""
        return window_rmse(windows - self.cue_windows[:, dof], self._starts)

    def column_rmse_from_sums(self, squared_sums: np.ndarray) -> np.ndarray:
        """(N,) per-trial RMSE from per-trial sums of squared errors (N,)."""
        return np.sqrt(squared_sums / self._lengths)

    def coefficients(self, intended_weight: float, unintended_weight: float,
                     objective: str = "pooled") -> np.ndarray:
        """(N, D) weights c such that Σ c · RMSE is the objective (docs/design.md,
        "Optimisation").

        ``"pooled"``: w_i · intended RMSE + w_u · unintended RMSE, c = w_i / (number of
        intended pairs) on intended pairs, w_u / (number of unintended pairs) on the others.
        ``"per-dof"``: the mean over the D DOFs of w_i · (the DOF's mean over its intended
        trials) + w_u · (its mean over its unintended trials), c = w_i / (D · n_i,d) and
        w_u / (D · n_u,d). 0 for a kind of pair that does not occur (its mean is absent).
        Summing c · RMSE over one DOF's column gives that DOF's exact share of the objective.
        """
        if objective == "per-dof":
            n_dofs = self.intended.shape[1]
            n_i = self.intended.sum(axis=0)
            n_u = self.intended.shape[0] - n_i
            c_i = np.where(n_i > 0, intended_weight / (n_dofs * np.maximum(n_i, 1)), 0.0)
            c_u = np.where(n_u > 0, unintended_weight / (n_dofs * np.maximum(n_u, 1)), 0.0)
            return np.where(self.intended, c_i[None, :], c_u[None, :])
        if objective != "pooled":
            raise ValueError(f"objective: expected 'pooled' or 'per-dof', got {objective!r}")
        n_intended = int(self.intended.sum())
        n_unintended = self.intended.size - n_intended
        c_i = intended_weight / n_intended if n_intended else 0.0
        c_u = unintended_weight / n_unintended if n_unintended else 0.0
        return np.where(self.intended, c_i, c_u)

    def output(self, thresholds: np.ndarray, gains: np.ndarray, *,
               stages: Mapping[str, np.ndarray] | None = None,
               **arrays: np.ndarray | None) -> np.ndarray:
        """(T, D) modified output, decoded with the bounds of ``gains``; with the optional
        output stages (docs/design.md, "Output stages"): ``stages`` (or keywords), a
        registered stage's name -> its (D,) array (None or absent: off)."""
        state = self.state(gains)
        given = {k: v for k, v in {**(stages or {}), **arrays}.items() if v is not None}
        if not given:
            return modify(state, thresholds, gains)
        return registry.staged_output(state, thresholds, gains, given, self.inputs)

    def kf_output(self) -> np.ndarray:
        """(T, D) plain Kalman filter output: state bounded to [-1, 1], unmodified."""
        return np.clip(self.state(np.ones((self.n_dofs, 2))), -1.0, 1.0)

    def scores(self, output: np.ndarray) -> Scores:
        """All metrics of a (T, D) output on the scored trials."""
        return score_output(
            output,
            self.aligned.kinematics,
            self.bounds,
            self.intended,
            self.aligned.rate_hz,
            self.window,
        )


class ColumnRecursion:
    """x_t = clip(a_t x_{t-1} + v_t, lower, upper) from x_{-1} = 0, for any bounds.

    a_t = ``a_head[t]`` for the filter's first (gain-converging) steps, then ``a``. The
    unclipped solution u is computed once (``scipy.signal.lfilter``); :meth:`run` starts from
    it. The head is stepped in plain Python floats; after it, for 0 < a < 1, the clipped
    recursion is solved in closed form, block by block (:meth:`_run_regimes`): while only the
    upper bound U bites, x_t = f_t - M_t with f the free solution from the last restart and
    M_t = max(a M_{t-1}, f_t - U) = a^t · max(0, running max of (f_s - U) a^-s), a running
    maximum numpy computes at once; symmetrically for the lower bound; the solution switches
    sides where it would cross the other bound. Its cost grows with the number of such
    switches (tens on NinaPro), not with the number of clipped samples (thousands): 2-4x
    faster there than stepping through them. Other a (never seen in a fitted filter) step in
    Python from a sample where u leaves the bounds until the clipped state has rejoined u to
    within ``SYNC``. Both agree with the literal loop to rounding (1e-15).
    """

    SYNC = 1e-13  # |x - u| below which x is taken to have rejoined the unclipped solution
    _MAX_BLOCK = 4096
    _FIRST_BLOCK = 32

    def __init__(self, a_head: np.ndarray, a: float, v: np.ndarray):
        self._a_head = [float(x) for x in a_head]
        self._a = float(a)
        self._v = v.tolist()
        head = len(self._a_head)
        u = np.empty(len(v))
        x = 0.0
        for t in range(min(head, len(v))):
            x = self._a_head[t] * x + self._v[t]
            u[t] = x
        if len(v) > head:
            u[head:] = lfilter([1.0], [1.0, -self._a], v[head:], zi=[self._a * x])[0]
        self.unclipped = u
        self._u = u.tolist()

    def run(self, lower: float, upper: float) -> np.ndarray:
        """(T,) clipped states for bounds [lower, upper]."""
        lower, upper = float(lower), float(upper)
        if 0.0 < self._a < 1.0 and lower < upper:
            return self._run_regimes(lower, upper)
        return self._run_stepwise(lower, upper)

    def _powers(self) -> tuple[np.ndarray, np.ndarray]:
        if not hasattr(self, "_pow"):
            block = int(min(self._MAX_BLOCK, max(16.0, 150.0 / -np.log10(self._a))))
            self._pow = self._a ** np.arange(block, dtype=np.float64)  # a^k, k < block
            self._ipow = 1.0 / self._pow  # a^-k <= 1e150
        return self._pow, self._ipow

    def _run_regimes(self, lower: float, upper: float) -> np.ndarray:
        u = self.unclipped
        n = len(u)
        out = u.copy()
        outside = (u > upper) | (u < lower)
        if not outside.any():
            return out
        a, a_head, v = self._a, self._a_head, self._v
        head = len(a_head)
        first = t = int(np.argmax(outside))
        x = float(u[t - 1]) if t > 0 else 0.0  # until here x has followed u
        while t < min(head, n):  # the gain-converging steps, literally
            x = a_head[t] * x + v[t]
            x = upper if x > upper else max(x, lower)
            out[t] = x
            t += 1
        if t >= n:
            return out
        pw, ipw = self._powers()
        block = len(pw)
        # Restart at s with the exact state x_s: f_t = u_t - a^(t-s) (u_s - x_s) is the free
        # solution from there; side +1 solves for the upper bound alone, -1 the lower.
        s = t - 1
        x_s = x if t > first else float(u[s])
        offset = float(u[s]) - x_s
        side = 1 if u[max(t, first)] > upper else -1
        carry, start, size = 0.0, t, self._FIRST_BLOCK
        while start < n:
            stop = min(n, start + size)
            size = min(block, 4 * size)
            m = stop - start
            f = u[start:stop]
            if offset != 0.0:
                f = f - (offset * a ** (start - s)) * pw[:m]
            if side > 0:
                excess = f - upper
                corr = pw[:m] * np.maximum(a * carry, np.maximum.accumulate(excess * ipw[:m]))
                x = np.where(corr <= excess, upper, np.minimum(f - corr, upper))
                cross = x < lower
            else:
                excess = lower - f
                corr = pw[:m] * np.maximum(a * carry, np.maximum.accumulate(excess * ipw[:m]))
                x = np.where(corr <= excess, lower, np.maximum(f + corr, lower))
                cross = x > upper
            if cross.any():  # the other bound bites: restart from it on that side
                j = int(np.argmax(cross))
                out[start : start + j] = x[:j]
                t = start + j
                bound = lower if side > 0 else upper
                out[t] = bound
                s, offset = t, float(u[t]) - bound
                side, carry, start, size = -side, 0.0, t + 1, self._FIRST_BLOCK
                continue
            out[start:stop] = x
            carry = float(corr[-1])
            start = stop
        return out

    def _run_stepwise(self, lower: float, upper: float) -> np.ndarray:
        u = self.unclipped
        out = u.copy()
        outside = np.flatnonzero((u > upper) | (u < lower))
        a_head, a, v, ul = self._a_head, self._a, self._v, self._u
        head, n, sync = len(a_head), len(v), self.SYNC
        k = 0
        while k < len(outside):
            t = start = int(outside[k])
            x = ul[t - 1] if t > 0 else 0.0  # until here x has followed u
            values = []
            while t < n:
                x = (a_head[t] if t < head else a) * x + v[t]
                if x > upper:
                    x = upper
                elif x < lower:
                    x = lower
                values.append(x)
                t += 1
                if -sync < x - ul[t - 1] < sync:
                    break
            out[start:t] = values
            k = int(np.searchsorted(outside, t))
        return out
