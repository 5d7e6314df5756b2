"""``python -m handtune.runtime unit.json --key pub.pem --lsl-in NAME --lsl-out NAME``: a
signed export run as a process of its own, feature frames in from one LSL stream, commands
out on another, at the decoder's rate on the live loop's own schedule and safety rules.

Exit status: 0 after a stop (SIGINT or SIGTERM ramp the hand to rest first), 2 when the unit
is refused (nothing is opened) or the input stream cannot be found. SIGUSR1 resumes after a
latched fault (bad frames kept coming), as the clinician's Resume does on the server.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

from .core import Runtime
from .unit import UnitError, summary


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m handtune.runtime",
                                description=__doc__.splitlines()[0])
    p.add_argument("unit", metavar="UNIT_JSON", help="a signed export (handtune export)")
    p.add_argument("--key", required=True, metavar="PEM",
                   help="the server's public key(s) (handtune keys export)")
    p.add_argument("--lsl-in", required=True, metavar="NAME",
                   help="the LSL stream of feature frames (the decoder's channel count)")
    p.add_argument("--lsl-out", required=True, metavar="NAME",
                   help="the LSL stream of commands to create (one channel per DOF)")
    p.add_argument("--wait", type=float, default=10.0, metavar="S",
                   help="how long to wait for the input stream (default 10 s)")
    p.add_argument("--seconds", type=float, default=None, metavar="S",
                   help="stop after S seconds (default: run until stopped)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        runtime = Runtime.load(args.unit, args.key)
    except UnitError as exc:
        print(f"handtune.runtime: refused: {exc}", file=sys.stderr)
        return 2
    from ..live.sinks import LslCommandOutlet
    from ..signals.sources import LslSource, SourceError

    info = summary({**runtime.info, "decoder": {"id": runtime.info["decoder"]},
                    "parameters": {"version": runtime.info["version"]}})
    source = LslSource(runtime.n_channels, name=args.lsl_in, timeout_s=args.wait)
    outlet = LslCommandOutlet(runtime.dof_names, runtime.rate_hz, name=args.lsl_out,
                              source_id=f"handtune-runtime-{info['decoder']}-v{info['version']}")
    outlet.open()
    loop = runtime.live_loop(source, sinks=[outlet])
    try:
        loop.open()
    except SourceError as exc:
        print(f"handtune.runtime: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGUSR1, lambda *_: loop.resume())
    print(f"handtune.runtime: decoder {info['decoder']} version {info['version']} (approved by "
          f"{info['approved_by']}: {info['reason'] or '-'}), {runtime.n_channels} channels "
          f"from LSL {args.lsl_in!r}, {len(runtime.dof_names)} commands to LSL "
          f"{args.lsl_out!r} at {runtime.rate_hz:g} Hz", flush=True)
    loop.start()
    end = None if args.seconds is None else time.monotonic() + args.seconds
    # Wakes for a signal at once (the handler sets the event) and twice a second to notice a
    # loop that failed or the end of --seconds.
    while not stop.wait(0.5) and loop.running:
        if end is not None and time.monotonic() >= end:
            break
    loop.stop(timeout=2.0)  # ramps every command to rest, then ends the loop
    status = loop.status()
    # liblsl sends in the background and has no flush: keep the outlet a moment, so that the
    # last commands (rest) reach the hand before the process ends.
    time.sleep(0.5)
    outlet.close()
    print(f"handtune.runtime: stopped after {status.stats.ticks} ticks ({status.stats.dropped} "
          f"dropped, {status.stats.late} late); faults {status.faults}", flush=True)
    return 1 if status.state == "failed" else 0


if __name__ == "__main__":
    sys.exit(main())
