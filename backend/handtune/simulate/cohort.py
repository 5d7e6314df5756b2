"""Cohorts: many simulated participants, one session file each."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .presets import _preset
from .session import simulate_session


def parse_cohort(spec: str | Mapping[str, int]) -> dict[str, int]:
    """``"amputee-emg:66,amputee-neural:22"`` (or that dict) -> {preset: count}."""
    if isinstance(spec, str):
        items: dict[str, int] = {}
        for part in filter(None, (s.strip() for s in spec.split(","))):
            name, sep, count = part.partition(":")
            if not sep or not count.strip().isdigit():
                raise ValueError(f"cohort: {part!r} is not 'preset:count'")
            items[name.strip()] = items.get(name.strip(), 0) + int(count)
    else:
        items = {str(k): int(v) for k, v in spec.items()}
    for name, count in items.items():
        _preset(name)
        if count < 0:
            raise ValueError(f"cohort: negative count {count} for {name!r}")
    return items


def simulate_cohort(
    spec: str | Mapping[str, int],
    out_dir: str | os.PathLike[str],
    seed: int = 0,
    **session_kwargs: Any,
) -> list[Path]:
    """Write one session file per participant: ``{preset}-{i:03d}.npz`` simulated with seed
    ``seed + i`` (presets differ in their seeding, so equal seeds are different people)."""
    out_dir = Path(out_dir)
    paths = []
    for name, count in parse_cohort(spec).items():
        for i in range(count):
            path = out_dir / f"{name}-{i:03d}.npz"
            simulate_session(name, seed + i, **session_kwargs).save(path)
            paths.append(path)
    return paths
