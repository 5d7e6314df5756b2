"""Stepwise Gram-Schmidt channel selection (docs/design.md, "Channel selection").

Each step picks the feature column that best explains any DOF's residual, then removes that
column's direction from every other column and from the residual. The arithmetic runs on the
Gram matrix G = ZᵀZ and the cross products ZᵀR, so one BLAS-3 product replaces k passes over
the (T, C) data; the choices equal the direct formulation's. G itself is never updated: a
step needs only its diagonal and the chosen column of the orthogonalised G, which is G's
column less the earlier steps' rank-one terms (C·s work at step s, where updating all of G
cost C² per step: ~20 % of the selection of 48 among 720 channels).
"""

from __future__ import annotations

import numpy as np


def _centred(name: str, value: np.ndarray) -> np.ndarray:
    array = np.array(value, dtype=np.float64, copy=True)
    if array.ndim != 2:
        raise ValueError(f"{name}: expected a 2-D array, got shape {array.shape}")
    array[~np.isfinite(array)] = 0.0
    array -= array.mean(axis=0)
    return array


def select_channels(kinematics: np.ndarray, features: np.ndarray, k: int = 48) -> list[int]:
    """Choose up to ``k`` feature columns by stepwise Gram-Schmidt.

    Args:
        kinematics: (T, D) the cue on the training samples.
        features: (T, C) baseline-subtracted features on the same samples.
        k: number of channels to keep.

    Returns:
        Column indices in selection order, never repeated; fewer than ``k`` when no remaining
        column explains any residual.
    """
    x = _centred("kinematics", kinematics)
    z = _centred("features", features)
    if x.shape[0] != z.shape[0]:
        raise ValueError(f"kinematics has {x.shape[0]} samples but features has {z.shape[0]}")
    n_channels = z.shape[1]
    k = min(int(k), n_channels)
    gram = z.T @ z  # (C, C)
    cross = z.T @ x  # (C, D): Zᵀ R with R = X - E, E = 0
    residual_norm2 = np.einsum("td,td->d", x, x)  # ||R_d||²
    norm2 = np.diag(gram).copy()  # of the orthogonalised columns
    # A column whose norm falls below this (relative to its start) is collinear with chosen ones.
    floor = 1e-10 * np.maximum(norm2, np.finfo(float).tiny)
    available = norm2 > floor
    # Row s: g / sqrt(g_jj) of step s, so that the orthogonalised G = G - Vᵀ V.
    steps = np.zeros((k, n_channels))
    chosen: list[int] = []
    for step in range(k):
        usable = available & (norm2 > floor)
        if not usable.any():
            break
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = 1.0 / np.sqrt(np.where(usable, norm2, 1.0))[:, None]
            rscale = np.where(residual_norm2 > 0, 1.0 / np.sqrt(residual_norm2), 0.0)
        score = np.abs(cross) * scale * rscale
        score[~usable] = -np.inf
        best = int(np.argmax(score.max(axis=1)))
        if not score[best].max() > 1e-12:
            break
        g = gram[:, best] - steps[:step, best] @ steps[:step]  # the orthogonalised column
        p = cross[best].copy()
        gjj = g[best]
        cross -= np.outer(g, p) / gjj  # Z'ᵀR' = ZᵀR - g pᵀ / gjj (Z' ⟂ q)
        norm2 -= g * g / gjj  # diag(Z'ᵀZ'), Z'ᵀZ' = ZᵀZ - g gᵀ / gjj
        steps[step] = g / np.sqrt(gjj)
        residual_norm2 = np.maximum(residual_norm2 - p * p / gjj, 0.0)
        available[best] = False
        chosen.append(best)
    return chosen
