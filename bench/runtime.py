"""The take-home runtime's speed: ``Runtime.step`` frames per second on one core, and the
cost of loading and verifying a signed export.

    .venv/bin/python bench/runtime.py [--frames 30000] [--channels 48]
    .venv/bin/python bench/under_load.py bench/runtime.py      # idle, then both cores busy

A simulated amputee-emg session (720 feature columns), a decoder of 48 selected channels and a
tuned parameter version with every output stage on; its signed export is loaded and verified,
then the session's frames (2 % of them NaN, implausible or missing) are stepped one at a
time in this process, pinned to one core with one BLAS thread. Target (issue 29): >= 10 000
frames per second. Prints figures; asserts nothing.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one core: before numpy loads BLAS
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from handtune.decoder import Decoder
from handtune.params import params_from_dicts
from handtune.runtime import Runtime
from handtune.simulate import simulate_session
from handtune.store import Store, session_summary
from runtime_support import export_to, tuned_dofs


def build(tmp: Path, channels: int) -> tuple[dict[str, tuple[Path, Path]], np.ndarray]:
    """Units of version 1 (the trained defaults, no stages) and of a tuned version with every
    stage on, their public key, and the session's features."""
    session = simulate_session("amputee-emg", seed=1)
    decoder = Decoder(channels=channels).fit(session, np.arange(0, session.n_trials, 2))
    store = Store(tmp / "data")
    path = tmp / "s.npz"
    session.save(path)
    tmp_file = store.tmp_path(".npz")
    os.replace(path, tmp_file)
    srow = store.add_session(tmp_file, session_summary(session), original_name="s.npz",
                             source="upload")
    ident = store.add_decoder(decoder, {}, session_id=srow["id"])["id"]
    params, _ = store.update_params(
        ident, lambda cur: params_from_dicts(cur.version, tuned_dofs(cur), cur.names),
        actor="bench", source="api", reason="bench")
    units = {"defaults, no stages": export_to(store, ident, 1, tmp / "v1.json"),
             "every stage on": export_to(store, ident, params.version, tmp / "tuned.json")}
    store.close()
    return units, session.features


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=30_000)
    parser.add_argument("--channels", type=int, default=48)
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    with tempfile.TemporaryDirectory() as tmp:
        units, features = build(Path(tmp), args.channels)
        for label, (unit, key) in units.items():
            run(label, unit, key, features, args.frames)


def run(label: str, unit: Path, key: Path, features: np.ndarray, n: int) -> None:
    size = unit.stat().st_size
    started = time.perf_counter()
    runtime = Runtime.load(unit, key)
    loaded = time.perf_counter() - started
    rng = np.random.default_rng(0)
    reps = -(-n // len(features))
    frames: list = list(np.tile(features, (reps, 1))[:n])
    for i in rng.choice(n, size=n // 50, replace=False):
        kind = int(i) % 3
        frames[i] = None if kind == 0 else np.full(features.shape[1], np.nan) if kind == 1 \
            else frames[i] * 0 + 1e9
    for frame in frames[:300]:  # warm up
        runtime.step(frame)
    step = runtime.step
    wall, cpu = time.perf_counter(), time.process_time()
    for frame in frames:
        step(frame)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    print(f"{label}: {features.shape[1]} columns, {len(runtime.decoder.channels_)} selected, "
          f"{size / 1e6:.2f} MB; load and verify {loaded * 1000:.1f} ms")
    print(f"  step: {n / wall:.0f} frames/s wall, {n / cpu:.0f} frames/s CPU "
          f"({cpu / n * 1e6:.1f} us CPU a frame) over {n} frames")


if __name__ == "__main__":
    main()
