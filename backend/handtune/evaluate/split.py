"""The seeded per-movement half split of a session's trials (docs/design.md, "Split")."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..decoder import Decoder
from ..session import Session


def split_trials(
    session: Session, seed: int = 0, trials: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """For each movement, a random ⌊n/2⌋ of its n trials train; the rest test.

    Args:
        session: the session whose ``movements()`` label the trials.
        seed: seed of ``np.random.default_rng``; the same seed gives the same split.
        trials: split only these trial indices (the nested protocol's inner split of the
            training trials); None splits all trials.

    Returns:
        (train, test): sorted int64 arrays of trial indices, disjoint, together ``trials``.
    """
    labels = session.movements()
    pool = np.arange(session.n_trials) if trials is None else np.unique(np.asarray(trials))
    pool = pool.astype(np.int64)
    if len(pool) and (pool.min() < 0 or pool.max() >= session.n_trials):
        raise ValueError(f"trials: expected indices in [0, {session.n_trials})")
    rng = np.random.default_rng(seed)
    train: list[int] = []
    # Movements in order of first appearance, so the draws do not depend on label spelling.
    for movement in dict.fromkeys(labels[i] for i in pool):
        members = np.array([i for i in pool if labels[i] == movement], dtype=np.int64)
        train.extend(rng.permutation(members)[: len(members) // 2].tolist())
    train_array = np.array(sorted(train), dtype=np.int64)
    test_array = np.setdiff1d(pool, train_array).astype(np.int64)
    return train_array, test_array


def fit_on_split(session: Session, *, channels: int = 48, seed: int = 0,
                 exclude: Sequence[int] = ()) -> tuple[
        Decoder, np.ndarray, np.ndarray]:
    """Split the trials (:func:`split_trials`) and fit a decoder on the training half.

    Returns:
        (the fitted decoder, train trials, test trials).

    Raises:
        ValueError: no movement has two trials, so the training half is empty.
    """
    train, test = split_trials(session, seed)
    if len(train) == 0:
        raise ValueError("split: no movement has 2 or more trials, so nothing to train on")
    return Decoder(channels=channels, exclude=exclude).fit(session, train), train, test
