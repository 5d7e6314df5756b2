"""The virtual hand-matching task (George et al., sec. 2.10; issue 6 part 5).

Each trial shows ``rest_s`` of rest, then holds a movement's DOFs at ``target`` (50 % of the
range) for ``duration_s``; the participant tries to match it. The conditions (e.g. the plain
Kalman filter and the current parameters) run in blocks in a randomised, counterbalanced
order (a balanced Latin square over repetitions: ABBA... for two) and are blinded: only the
parameters change, the stream never says which condition runs.

Scoring: the reaction lag L is found once per task by cross-correlating the command with the
target over every condition together, and the command is advanced by L for all of them alike
(so no condition is favoured). Per trial: intended and unintended RMSE over its hold window,
and the hold duration (longest time every DOF is within ±window of its target).
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..decoder.lag import MAX_LAG_S, best_lag, max_lag_samples
from ..evaluate.metrics import (
    HOLD_WINDOW,
    hold_duration,
    intended_rmse,
    trial_rmse,
    unintended_rmse,
)
from ..session import DOF_NAMES
from .control import LiveParams
from .loop import Plan
from .tick import Tick


@dataclasses.dataclass(frozen=True)
class TaskConfig:
    """Settings of a hand-matching task (defaults: the paper's)."""

    movements: tuple[tuple[str, tuple[float, ...]], ...]
    trials: int = 4
    duration_s: float = 7.0
    rest_s: float = 1.0
    target: float = 0.5
    window: float = HOLD_WINDOW
    conditions: tuple[str, ...] = ("kf", "current")
    seed: int = 0

    def __post_init__(self) -> None:
        if int(self.trials) != self.trials or self.trials < 1:
            raise ValueError(f"trials: expected a positive integer, got {self.trials}")
        for name in ("duration_s", "rest_s", "target", "window"):
            value = float(getattr(self, name))
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name}: expected a finite value >= 0, got {value}")
        if self.duration_s <= 0:
            raise ValueError("duration_s: must be > 0")
        if not 0 < self.target <= 1:
            raise ValueError(f"target: expected a value in (0, 1], got {self.target}")
        if not self.movements:
            raise ValueError("movements: empty")
        if not self.conditions or len(set(self.conditions)) != len(self.conditions):
            raise ValueError(f"conditions: expected distinct names, got {list(self.conditions)}")


def latin_square(n: int) -> list[list[int]]:
    """Williams' balanced Latin square: every condition follows every other equally often
    (for odd n, the square and its mirror)."""
    first, lo, hi = [0], 1, n - 1
    while len(first) < n:
        first.append(lo)
        lo += 1
        if len(first) < n:
            first.append(hi)
            hi -= 1
    rows = [[(c + i) % n for c in first] for i in range(n)]
    if n % 2:
        rows += [row[::-1] for row in rows]
    return rows


@dataclasses.dataclass(frozen=True, eq=False)
class TaskPlan:
    """The schedule, one entry per loop slot.

    Attributes:
        target: (S, D) target shown at each slot.
        condition: (S,) index into ``conditions`` whose parameters run at that slot.
        trials: one dict per trial (index, block, repetition, condition, movement, window).
        block_order: conditions of the blocks in order.
    """

    config: TaskConfig
    dof_names: tuple[str, ...]
    rate_hz: float
    target: np.ndarray
    condition: np.ndarray
    trials: tuple[dict[str, Any], ...]
    block_order: tuple[str, ...]

    @property
    def n_slots(self) -> int:
        return len(self.condition)


def make_plan(config: TaskConfig, dof_names: Sequence[str], rate_hz: float) -> TaskPlan:
    """Randomised, counterbalanced schedule of ``config`` for a decoder's DOFs."""
    names = tuple(dof_names)
    index = {d: i for i, d in enumerate(names)}
    movements = []
    for label, direction in config.movements:
        direction = np.asarray(direction, dtype=np.float64)
        moved = [DOF_NAMES[j] for j in np.flatnonzero(direction)]
        missing = [d for d in moved if d not in index]
        if missing:
            raise ValueError(f"movement {label!r} moves {missing}, which this decoder lacks")
        local = np.zeros(len(names))
        for j in np.flatnonzero(direction):
            local[index[DOF_NAMES[j]]] = np.sign(direction[j]) * config.target
        movements.append((label, local))
    rng = np.random.default_rng(config.seed)
    n_cond = len(config.conditions)
    mapping = rng.permutation(n_cond)  # which condition is "A", "B", ...
    square = latin_square(n_cond)
    rest, hold = round(config.rest_s * rate_hz), round(config.duration_s * rate_hz)
    tail = max(rest, max_lag_samples(rate_hz))
    targets, conditions, trials, blocks = [], [], [], []
    slot = 0
    for repetition in range(config.trials):
        for c in square[repetition % len(square)]:
            cond = int(mapping[c])
            blocks.append(config.conditions[cond])
            for m in rng.permutation(len(movements)):
                label, local = movements[m]
                targets += [np.zeros((rest, len(names))), np.repeat(local[None], hold, 0)]
                conditions.append(np.full(rest + hold, cond))
                start = slot + rest
                trials.append({
                    "index": len(trials),
                    "block": len(blocks) - 1,
                    "repetition": repetition,
                    "condition": config.conditions[cond],
                    "movement": label,
                    "window": (start, start + hold),
                })
                slot = start + hold
    targets.append(np.zeros((tail, len(names))))
    conditions.append(np.full(tail, conditions[-1][-1]))
    return TaskPlan(
        config=config,
        dof_names=names,
        rate_hz=float(rate_hz),
        target=np.concatenate(targets),
        condition=np.concatenate(conditions).astype(np.int64),
        trials=tuple(trials),
        block_order=tuple(blocks),
    )


def cross_lag(command: np.ndarray, target: np.ndarray, rate_hz: float,
              max_lag_s: float = MAX_LAG_S) -> int:
    """Lag L (0..max_lag_s, samples) maximising the correlation of ``target`` at t with
    ``command`` at t + L, summed over DOFs (both (T, D); NaN samples count as the mean): the
    decoder's one cross-correlation, :func:`handtune.decoder.lag.best_lag`."""
    command = np.asarray(command, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    c = np.nan_to_num(command - np.nanmean(command, axis=0))
    g = np.nan_to_num(target - np.nanmean(target, axis=0))
    return best_lag(g, c, max_lag_samples(rate_hz, max_lag_s))


def score_task(plan: TaskPlan, command: np.ndarray) -> dict[str, Any]:
    """Per-trial and per-condition scores of a recorded task.

    Args:
        plan: the schedule that ran.
        command: (S, D) the command at each slot (NaN where a slot was dropped).
    """
    config, rate = plan.config, plan.rate_hz
    command = np.asarray(command, dtype=np.float64)
    lag = cross_lag(command, plan.target, rate)
    aligned = np.full_like(command, np.nan)
    aligned[: len(command) - lag] = command[lag:]
    aligned = np.where(np.isfinite(aligned), aligned, 0.0)  # a dropped slot counts as rest
    bounds = np.array([t["window"] for t in plan.trials], dtype=np.int64)
    rmse = trial_rmse(aligned, plan.target, bounds)
    intended = np.stack([plan.target[a] != 0 for a, _ in bounds])
    trials = []
    for i, (trial, (a, b)) in enumerate(zip(plan.trials, bounds)):
        trials.append({
            **{k: v for k, v in trial.items() if k != "window"},
            "window_s": [a / rate, b / rate],
            "intended_rmse": intended_rmse(rmse[i : i + 1], intended[i : i + 1]),
            "unintended_rmse": unintended_rmse(rmse[i : i + 1], intended[i : i + 1]),
            "hold_s": hold_duration(aligned[a:b], plan.target[a:b], config.window, rate),
        })
    conditions = {}
    for name in config.conditions:
        rows = [k for k, t in enumerate(trials) if t["condition"] == name]
        holds = [trials[k]["hold_s"] for k in rows]
        conditions[name] = {
            "n_trials": len(rows),
            "intended_rmse": intended_rmse(rmse[rows], intended[rows]),
            "unintended_rmse": unintended_rmse(rmse[rows], intended[rows]),
            "hold_s": float(np.mean(holds)) if holds else None,
            "hold_s_median": float(np.median(holds)) if holds else None,
        }
    return {
        "lag_samples": int(lag),
        "lag_s": lag / rate,
        "block_order": list(plan.block_order),
        "conditions": conditions,
        "trials": trials,
    }


class TaskRun:
    """Runs a plan on a loop: the loop's director (targets and blinded parameters per slot)
    and a sink (records the command per slot). Thread-safe to poll from anywhere.

    Args:
        plan: the schedule.
        params: condition name -> the parameters it runs with.
    """

    def __init__(self, plan: TaskPlan, params: Mapping[str, LiveParams]):
        missing = [c for c in plan.config.conditions if c not in params]
        if missing:
            raise ValueError(f"task: no parameters for condition(s) {missing}")
        self.schedule = plan
        self._params = [params[c] for c in plan.config.conditions]
        self.command = np.full((plan.n_slots, len(plan.dof_names)), np.nan)
        self.done = threading.Event()
        self._start: int | None = None
        self._pending: int | None = None
        self._recorded = 0

    @property
    def progress(self) -> float:
        return self._recorded / self.schedule.n_slots

    def plan(self, slot: int, seq: int) -> Plan | None:
        """The loop's Director protocol."""
        if self._start is None:
            self._start = slot
        i = slot - self._start
        if i >= self.schedule.n_slots or self.done.is_set():
            self._pending = None
            self.done.set()
            return None
        self._pending = i
        return Plan(self.schedule.target[i], self._params[self.schedule.condition[i]])

    def emit(self, tick: Tick) -> None:
        i, self._pending = self._pending, None
        if i is not None:
            self.command[i] = tick.command
            self._recorded = i + 1
            if i + 1 == self.schedule.n_slots:
                self.done.set()

    def cancel(self) -> None:
        self.done.set()

    def result(self) -> dict[str, Any]:
        return score_task(self.schedule, self.command)
