"""Benchmark: raw signals -> features, on one core.

Prints seconds of signal processed per second of wall time for 32-channel EMG at 1 kHz and
192 electrodes at 30 kHz (in 1 s chunks, as a file is converted, and in 1/30 s chunks, as a live
stream arrives), and the peak memory of streaming 10 s and 60 s of neural signal (memory must
not grow with the recording's length). Targets (issue 4): EMG >= 100x, neural >= 2x real time.
Runs in well under a minute.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # before numpy is imported

import resource
import time
import tracemalloc

import numpy as np

from handtune.features import EmgFeatures, NeuralFeatures


def pin_one_core() -> str:
    if hasattr(os, "sched_setaffinity"):
        core = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {core})
        return f"pinned to CPU {core}"
    return "not pinned (no sched_setaffinity)"


def throughput(extractor, rate: float, channels: int, seconds: float, chunk_s: float) -> float:
    """Seconds of signal per second of wall time (the same noise block fed repeatedly)."""
    rows = max(1, round(rate * chunk_s))
    block = np.random.default_rng(0).standard_normal((rows, channels)) * 20.0
    n_chunks = max(1, round(seconds / chunk_s))
    extractor.process(block)  # warm up (imports, first allocations)
    start = time.perf_counter()
    for _ in range(n_chunks):
        extractor.process(block)
    return n_chunks * rows / rate / (time.perf_counter() - start)


def streaming_peak(seconds: int) -> int:
    """Peak traced bytes while streaming ``seconds`` of 192-electrode voltage in 0.25 s chunks."""
    block = (np.random.default_rng(1).standard_normal((7500, 192)) * 20.0).astype(np.float32)
    extractor = NeuralFeatures(30000.0, 192)
    tracemalloc.start()
    frames = 0
    for _ in range(seconds * 4):
        frames += len(extractor.process(block))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert frames == seconds * 30
    return peak


def main() -> None:
    print(f"features benchmark, one core ({pin_one_core()}), numpy {np.__version__}")
    emg_file = throughput(EmgFeatures(1000.0, 32), 1000.0, 32, 20.0, 1.0)
    emg_live = throughput(EmgFeatures(1000.0, 32), 1000.0, 32, 10.0, 1 / 30)
    print(f"EMG 32 ch @ 1 kHz -> 528 features: {emg_file:8.1f}x real time (1 s chunks)")
    print(f"                                   {emg_live:8.1f}x real time (1/30 s chunks)")
    neural_file = throughput(NeuralFeatures(30000.0, 192), 30000.0, 192, 8.0, 1.0)
    neural_live = throughput(NeuralFeatures(30000.0, 192), 30000.0, 192, 4.0, 1 / 30)
    print(f"neural 192 el @ 30 kHz -> 192 rates: {neural_file:6.1f}x real time (1 s chunks)")
    print(f"                                     {neural_live:6.1f}x real time (1/30 s chunks)")
    short, long = streaming_peak(10), streaming_peak(60)
    print(
        f"neural streaming peak memory (tracemalloc): 10 s {short / 2**20:.1f} MiB, "
        f"60 s {long / 2**20:.1f} MiB (ratio {long / short:.2f}; "
        f"60 s of raw float32 would be {60 * 30000 * 192 * 4 / 2**20:.0f} MiB)"
    )
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"process peak RSS: {rss:.0f} MiB")
    ok = emg_file >= 100 and neural_file >= 2 and long < 1.2 * short
    print("targets (EMG >= 100x, neural >= 2x, memory flat):", "met" if ok else "NOT MET")


if __name__ == "__main__":
    main()
