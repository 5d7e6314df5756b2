"""A simulated participant on Lab Streaming Layer: raw EMG (and neural voltage) of
``handtune.simulate`` in real time, following the cue of the recording handtune runs (closed
loop): try the Signals and Record views without an amplifier.

    .venv/bin/python scripts/lsl_raw_participant.py --url http://127.0.0.1:8000 --token TOKEN \\
        [--preset amputee-emg] [--seed 0] [--type EXG] [--emg-rate 2000] [--neural 16] \\
        [--fault emg3=flat --fault emg7=clipped --fault emg12=mains50]

Publishes ``<type>-emg`` (32 channels) and, with ``--neural N``, ``<type>-neural`` (N electrodes
at 30 kHz), both of LSL type ``--type``: in handtune, check the source ``lsl-raw`` of that type.
Each 1/30 s it reads the hand's cue from ``GET /api/recordings/current`` (rest when no
recording runs) and sends the samples its intent makes. ``--fault`` breaks a channel (flat,
clipped, mains50, mains60, noisy) to see the signal check's flags. Ctrl-C ends it.
"""

from __future__ import annotations

import argparse
import time

import httpx
import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--url", default=None, help="handtune's address (follow its cue)")
    parser.add_argument("--token", default=None, help="an API token of handtune")
    parser.add_argument("--preset", default="amputee-emg")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--type", default="EXG", help="the streams' LSL type")
    parser.add_argument("--emg-rate", type=float, default=2000.0)
    parser.add_argument("--neural", type=int, default=0, help="neural electrodes at 30 kHz")
    parser.add_argument("--fault", action="append", default=[], help="channel=fault")
    parser.add_argument("--seconds", type=float, default=None, help="stop after this long")
    args = parser.parse_args()

    import pylsl

    from handtune.simulate import Participant
    from handtune.simulate.raw_stream import CueFollower, RawParticipantStream, lsl_stream_infos

    faults = dict(f.split("=", 1) for f in args.fault)
    participant = Participant.from_preset(args.preset, args.seed)
    stream = RawParticipantStream(participant, emg_rate_hz=args.emg_rate,
                                  neural_rate_hz=30000.0 if args.neural else None,
                                  neural_electrodes=args.neural or None, faults=faults)
    follower = CueFollower(participant)
    outlets = {info.name().rsplit("-", 1)[1]: pylsl.StreamOutlet(info)
               for info in lsl_stream_infos(stream, name=args.type, stream_type=args.type)}
    client = None
    if args.url:
        headers = {"Authorization": f"Bearer {args.token}"} if args.token else {}
        client = httpx.Client(base_url=args.url, headers=headers, timeout=2)
    print(f"streaming {', '.join(outlets)} of type {args.type!r}"
          + (f", following {args.url}" if client else ""))
    cue = np.zeros(6)
    t0 = time.perf_counter()
    k = 0
    try:
        while args.seconds is None or k < args.seconds * 30:
            if client is not None and k % 2 == 0:  # 15 times a second
                try:
                    r = client.get("/api/recordings/current")
                    state = r.json() if r.status_code == 200 else None
                    running = state is not None and state["state"] == "running"
                    cue = np.array(state["cue"]) if running else np.zeros(6)
                except httpx.HTTPError:
                    cue = np.zeros(6)
            for kind, x in stream.frame(follower.step(cue)).items():
                outlets[kind].push_chunk(x)
            k += 1
            delay = t0 + k / 30 - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()
