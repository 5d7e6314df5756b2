"""Signal monitor and recording benchmark (issue 16): the real-time factor of monitoring and
recording 32 EMG channels at 2 kHz plus 96 neural electrodes at 30 kHz on one core, and what a
recording costs the live loop's tick.

    .venv/bin/python bench/recording.py [--seconds 20] [--loop-seconds 20]

1. **Real-time factor**, on one core (this process pinned to CPU 0, one BLAS thread): ``seconds``
   of raw signal of a simulated participant (rendered beforehand, not timed) go in blocks of one 30 Hz frame
   through what the acquisition thread does with each block: the signal monitor (levels and
   flags), the raw-trace ring, the recording's feature extractors (EMG: 32 + 496 MAV features,
   neural: 96 threshold-crossing rates), the raw writer (to the temporary directory) and the
   recording's frame bookkeeping. Real-time factor = signal seconds / processing seconds;
   the goal is >= 3. Then the same over real LSL outlets on loopback fed in real time by a
   process on the other core, counting the acquisition thread's own CPU time
   (``time.thread_time``; both figures are CPU time, so other load on the core does not
   count).
2. **Tick cost**: the 30 Hz :class:`~handtune.live.LiveLoop` (a decoder of the standard
   simulated session, 720 channels, 48 selected; the closed-loop simulator as source) runs for
   ``loop-seconds`` in real time, alone, then beside a recording of the raw LSL streams (fed in
   real time by a process on the other core): in the same process (a thread), and in the
   acquisition process (:mod:`handtune.signals.acquisition_process`, as the live process runs
   it). Loop and recording on CPU 0. Prints the tick's mean, p99 and max cost, late and
   dropped ticks.

Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import tempfile
import threading
import time
import uuid
from pathlib import Path

import numpy as np

EMG_RATE, NEURAL_RATE = 2000.0, 30000.0
N_NEURAL = 96
BLOCK_S = 0.1 / 3  # one 30 Hz frame per block, as an amplifier's chunks come


def _pin(cpu: int) -> None:
    try:
        os.sched_setaffinity(0, {cpu})
    except (AttributeError, OSError):
        pass


def _render(seconds: float, seed: int = 0) -> dict[str, np.ndarray]:
    from handtune.signals.recording import CuePlan, RecordingConfig
    from handtune.simulate import Participant
    from handtune.simulate.raw_stream import CueFollower, RawParticipantStream

    p = Participant.from_preset("amputee-neural", seed)  # 192 electrodes; 96 rendered
    stream = RawParticipantStream(p, emg_rate_hz=EMG_RATE, neural_rate_hz=NEURAL_RATE,
                                  neural_electrodes=N_NEURAL, seed=seed)
    follower = CueFollower(p)
    plan = CuePlan(RecordingConfig(hold_s=2.0, rest_s=1.0))
    frames = round(seconds * 30)
    cues = [plan.cue(k // plan.unit_frames, k % plan.unit_frames) for k in range(frames)]
    return stream.frames([follower.step(c) for c in cues])


def _job(tmp: str, streams, dtypes):
    """A recording of the raw streams on a stand-in adapter (what RecordingJob needs)."""
    from handtune.signals.acquisition import RawAdapter, RecordingJob
    from handtune.signals.monitor import Channel
    from handtune.signals.recording import RecordingConfig

    adapter = RawAdapter.__new__(RawAdapter)
    adapter.spec = {"kind": "lsl-raw", "type": "bench"}
    adapter.raw_streams = streams
    adapter.dtypes = dtypes
    adapter.keys = tuple(s.kind for s in streams)
    adapter.rates = tuple(s.rate_hz for s in streams)
    adapter.channels = [Channel(0, n, s.kind, k, s.rate_hz)
                        for k, s in enumerate(streams) for n in s.channel_names]
    from handtune.signals.raw_sources import RawFrames

    probe = RawFrames(streams)
    adapter.feature_names, adapter.feature_kinds = probe.names, probe.kinds
    out = {"session": str(Path(tmp) / "s.npz"), "raw": str(Path(tmp) / "r.npz")}
    return adapter, RecordingJob("rec_bench", adapter, RecordingConfig(), clock="real",
                                 out=out, meta={}, exclude=[], raw_max_bytes=64 * 1024**3,
                                 tmp_dir=tmp)


def _cpu_seconds(pid: int) -> float:
    """A process's user + system CPU time, all its threads (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def realtime_factor(seconds: float) -> None:
    from handtune.decoder.threads import blas_threads
    from handtune.signals.acquisition import _Ring
    from handtune.signals.monitor import SignalMonitor
    from handtune.signals.raw_sources import RawStream

    print(f"rendering {seconds:g} s of raw signal (32 EMG at 2 kHz, {N_NEURAL} neural at "
          "30 kHz)...")
    raw = _render(seconds)
    streams = [RawStream("neural", "n", NEURAL_RATE, tuple(f"neural{i}" for i in range(N_NEURAL))),
               RawStream("emg", "e", EMG_RATE, tuple(f"emg{i}" for i in range(32)))]
    _pin(0)
    with tempfile.TemporaryDirectory() as tmp, blas_threads():
        adapter, job = _job(tmp, streams, {"neural": np.float32, "emg": np.float32})
        monitor = SignalMonitor(adapter.channels, [(r, True) for r in adapter.rates])
        rings = [_Ring(NEURAL_RATE, N_NEURAL, 2.0), _Ring(EMG_RATE, 32, 2.0)]
        job.begin({"neural": 0, "emg": 0})
        from handtune.features import FrameSchedule

        n_blocks = round(seconds / BLOCK_S)
        ends = {k: FrameSchedule(r).end(np.arange(-1, n_blocks))
                for k, r in (("neural", NEURAL_RATE), ("emg", EMG_RATE))}
        parts = {"monitor": 0.0, "record": 0.0}
        started, cpu_started = time.perf_counter(), time.thread_time()
        for b in range(n_blocks):
            block = {k: raw[k][ends[k][b] : ends[k][b + 1]] for k in ("neural", "emg")}
            t0 = time.thread_time()
            updated = False
            for s, key in enumerate(("neural", "emg")):
                rings[s].push(block[key])
                updated |= monitor.push(s, block[key], update=False)
            if updated:
                monitor.update()
            t1 = time.thread_time()
            job.consume(block)
            parts["monitor"] += t1 - t0
            parts["record"] += time.thread_time() - t1
        elapsed = time.perf_counter() - started
        cpu = time.thread_time() - cpu_started
        job.cancel()
    signal_s = n_blocks * BLOCK_S
    print(f"in memory, one core: {signal_s:.1f} s of signal took {cpu:.2f} s of CPU "
          f"({elapsed:.2f} s of wall time on the shared core): real-time factor "
          f"{signal_s / cpu:.1f} (monitor {parts['monitor']:.2f} s, recording "
          f"{parts['record']:.2f} s: features, raw writer, bookkeeping)")
    print(f"  monitor flags at the end: {sum(bool(f) for f in monitor.flags())} of "
          f"{len(monitor.flags())} channels flagged")


# -- the LSL sender, a process of its own on the other core -------------------------------------------
def _sender(stream_type: str, seconds: float, realtime: bool, ready: object,
            done: object) -> None:
    import pylsl

    from handtune.simulate import Participant
    from handtune.simulate.raw_stream import RawParticipantStream, lsl_stream_infos

    _pin(1)
    p = Participant.from_preset("amputee-neural", 1)
    stream = RawParticipantStream(p, emg_rate_hz=EMG_RATE, neural_rate_hz=NEURAL_RATE,
                                  neural_electrodes=N_NEURAL, seed=1)
    outlets = {info.name().rsplit("-", 1)[1]: pylsl.StreamOutlet(info, chunk_size=0,
                                                                  max_buffered=120)
               for info in lsl_stream_infos(stream, name=stream_type, stream_type=stream_type)}
    frames = [stream.frame(np.zeros(6)) for _ in range(60)]  # 2 s, sent again and again
    ready.set()  # type: ignore[attr-defined]
    time.sleep(3.0)  # the receiver opens its inlets
    t0 = time.perf_counter()
    for k in range(round(seconds * 30)):
        if realtime:
            delay = t0 + k / 30 - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        for kind, x in frames[k % len(frames)].items():
            outlets[kind].push_chunk(x)
    done.wait(600)  # type: ignore[attr-defined]  # the outlets live until the receiver is done


def lsl_factor(seconds: float) -> None:
    from handtune.decoder.threads import blas_threads
    from handtune.signals.acquisition import Acquisition
    from handtune.signals.recording import RecordingConfig

    stream_type = f"bench-{uuid.uuid4().hex[:6]}"
    ctx = multiprocessing.get_context("spawn")
    ready, done = ctx.Event(), ctx.Event()
    sender = ctx.Process(target=_sender, args=(stream_type, seconds + 1, True, ready, done),
                         daemon=True)
    sender.start()
    ready.wait(60)
    _pin(0)
    with tempfile.TemporaryDirectory() as tmp, blas_threads():
        acq = Acquisition({"kind": "lsl-raw", "name": None, "type": stream_type,
                           "timeout_s": 10.0})
        acq.open()
        from handtune.signals.acquisition import RecordingJob

        job = RecordingJob("rec_bench", acq.adapter, RecordingConfig(), clock="real",
                           out={"session": f"{tmp}/s.npz", "raw": f"{tmp}/r.npz"}, meta={},
                           exclude=[], raw_max_bytes=64 * 1024**3, tmp_dir=tmp)
        acq.attach(job)
        cpu = [0.0]

        def run() -> None:
            started = time.thread_time()
            acq._main()
            cpu[0] = time.thread_time() - started

        acq.state = "running"
        thread = threading.Thread(target=run)
        thread.start()
        deadline = time.monotonic() + 20 * seconds
        while acq.counts.get("neural", 0) < seconds * NEURAL_RATE and time.monotonic() < deadline:
            time.sleep(0.2)
        got = acq.counts.get("neural", 0) / NEURAL_RATE
        acq._stop.set()
        thread.join(10)
        job.cancel()
    done.set()
    sender.join(10)
    print(f"over LSL on loopback (sent in real time from the other core): {got:.1f} s of "
          f"signal took the acquisition thread {cpu[0]:.2f} s of CPU: real-time factor "
          f"{got / cpu[0]:.1f}")


# -- the live loop's tick ---------------------------------------------------------------------------
def tick_cost(seconds: float) -> None:
    from handtune.decoder.threads import blas_threads
    from handtune.evaluate import fit_on_split
    from handtune.live import LiveLoop, LiveParams, SimulatorSource
    from handtune.signals.acquisition import Acquisition, RecordingJob
    from handtune.signals.acquisition_process import AcquisitionProcess
    from handtune.signals.recording import RecordingConfig
    from handtune.simulate import Participant, simulate_session

    session = simulate_session("amputee-emg", 0)
    decoder, _, _ = fit_on_split(session)
    params = LiveParams.build(decoder.thresholds_, decoder.gains_)

    def loop_run(where: str | None) -> dict:
        """The loop alone (None), or beside a recording of the raw LSL streams in this
        process (``"thread"``) or in the acquisition process (``"process"``, as deployed)."""
        stream_type = f"bench-{uuid.uuid4().hex[:6]}"
        sender = acq = job = proc = ident = done = None
        tmp = tempfile.mkdtemp()
        spec = {"kind": "lsl-raw", "name": None, "type": stream_type, "timeout_s": 10.0}
        out = {"session": f"{tmp}/s.npz", "raw": f"{tmp}/r.npz"}
        if where is not None:
            ctx = multiprocessing.get_context("spawn")
            ready, done = ctx.Event(), ctx.Event()
            sender = ctx.Process(target=_sender,
                                 args=(stream_type, seconds + 3, True, ready, done), daemon=True)
            sender.start()
            ready.wait(60)
        if where == "thread":
            acq = Acquisition(spec)
            acq.open()
            job = RecordingJob("rec_bench", acq.adapter, RecordingConfig(), clock="real",
                               out=out, meta={}, exclude=[], raw_max_bytes=64 * 1024**3,
                               tmp_dir=tmp)
            acq.attach(job)
            acq.start()
        elif where == "process":
            proc = AcquisitionProcess()  # inherits this process's CPU (0)
            ident = proc.record(spec, RecordingConfig(), clock="real", out=out, meta={},
                                exclude=None, raw_max_bytes=64 * 1024**3, tmp_dir=tmp)["id"]
        if where is not None:
            time.sleep(1.5)
        cpu0 = _cpu_seconds(proc._proc.pid) if proc is not None else 0.0
        frames0 = proc.recording(ident)["source_frames"] if proc is not None else 0
        source = SimulatorSource(Participant.from_preset("amputee-emg", 0), decoder.dof_names_)
        loop = LiveLoop(decoder, source, params)
        loop.start()
        time.sleep(seconds)
        st = loop.status()
        loop.stop()
        recorded = 0.0
        if acq is not None:
            recorded = acq.counts.get("neural", 0) / NEURAL_RATE
            acq.stop()
            job.cancel()
        process_rtf = None
        if proc is not None:
            frames = proc.recording(ident)["source_frames"]
            recorded = frames / 30.0
            process_rtf = (frames - frames0) / 30.0 / (_cpu_seconds(proc._proc.pid) - cpu0)
            proc.command(ident, "cancel")
            proc.shutdown()
        if sender is not None:
            done.set()
            sender.join(10)
        s = st.stats
        return {"ticks": s.ticks, "mean": s.cost_mean_ms, "p99": s.cost_p99_ms,
                "max": s.cost_max_ms, "late": s.late, "dropped": s.dropped,
                "jitter_p99": s.jitter_p99_ms, "recorded_s": recorded,
                "priority": st.priority, "process_rtf": process_rtf}

    _pin(0)
    with blas_threads():
        for label, where in (("alone", None),
                             ("with a recording in the same process", "thread"),
                             ("with a recording in the acquisition process", "process")):
            r = loop_run(where)
            extra = (f"; {r['recorded_s']:.1f} s of raw signal recorded meanwhile"
                     if where else "")
            if r["process_rtf"] is not None:
                extra += (f" (the acquisition process, LSL threads included: real-time factor "
                          f"{r['process_rtf']:.1f})")
            print(f"live loop tick {label}: {r['ticks']} ticks, cost mean {r['mean']:.3f} ms, "
                  f"p99 {r['p99']:.3f} ms, max {r['max']:.3f} ms; late {r['late']}, dropped "
                  f"{r['dropped']}; period jitter p99 {r['jitter_p99']:.3f} ms ({r['priority']})"
                  f"{extra}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--loop-seconds", type=float, default=20.0)
    args = parser.parse_args()
    print(f"cores: {os.cpu_count()}, load average {os.getloadavg()[0]:.1f}")
    realtime_factor(args.seconds)
    lsl_factor(args.seconds)
    tick_cost(args.loop_seconds)


if __name__ == "__main__":
    main()
