"""``python -m handtune.runtime`` as a process of its own on real LSL streams (loopback): it
reads feature frames, sends the commands the runtime computes, ramps to rest on SIGTERM and
refuses a tampered unit before opening anything."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid

import numpy as np
import pylsl
import pytest

from handtune.runtime import Runtime
from runtime_support import export_to, make_store


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lsl")
    store, ident, version, session = make_store(tmp)
    path, key = export_to(store, ident, version, tmp / "unit.json")
    store.close()
    return path, key, session


def _start(*args: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, "-m", "handtune.runtime", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def test_runtime_process_runs_the_unit_on_lsl(exported):
    path, key, session = exported
    runtime = Runtime.load(path, key)
    # A frame from a movement, held: every DOF's command converges (position and leaky to a
    # level, velocity to a bound, latching holds), so the process and the runtime can meet.
    frame = session.features[int(session.trial_bounds[3][0]) + 20]
    expected = None
    for _ in range(600):
        expected = runtime.step(frame)
    assert np.max(np.abs(expected)) > 0.1

    tag = uuid.uuid4().hex[:8]
    info = pylsl.StreamInfo(f"ht-features-{tag}", "Features", runtime.n_channels, 30.0,
                            pylsl.cf_double64, f"ht-features-{tag}")
    features = pylsl.StreamOutlet(info)
    process = _start(str(path), "--key", str(key), "--lsl-in", f"ht-features-{tag}",
                     "--lsl-out", f"ht-commands-{tag}", "--wait", "30")
    try:
        streams = pylsl.resolve_byprop("name", f"ht-commands-{tag}", 1, 60.0)
        assert streams, process.stderr.read() if process.poll() is not None else "no stream"
        assert streams[0].channel_count() == len(runtime.dof_names)
        inlet = pylsl.StreamInlet(streams[0])
        inlet.open_stream(30.0)
        received = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            sample, _ = inlet.pull_sample(timeout=2.0)  # the next tick's command
            features.push_sample(frame.tolist())  # one frame per tick
            if sample is None:
                continue
            received.append(np.array(sample))
            if len(received) > 30 and np.allclose(received[-1], expected, atol=1e-6, rtol=0):
                break
        assert np.allclose(received[-1], expected, atol=1e-6, rtol=0), (received[-1], expected)

        process.send_signal(signal.SIGTERM)
        ramp = []
        deadline = time.monotonic() + 30
        while process.poll() is None and time.monotonic() < deadline:
            sample, _ = inlet.pull_sample(timeout=0.5)
            if sample is not None:
                ramp.append(np.array(sample))
        assert process.wait(timeout=30) == 0
        assert ramp and np.all(ramp[-1] == 0.0)  # stopped at rest
        assert "stopped after" in process.stdout.read()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


def test_runtime_process_refuses_a_tampered_unit(exported, tmp_path):
    path, key, _ = exported
    data = bytearray(path.read_bytes())
    data[data.index(b'"lag_samples":') + len(b'"lag_samples":')] ^= 1
    bad = tmp_path / "bad.json"
    bad.write_bytes(bytes(data))
    process = _start(str(bad), "--key", str(key), "--lsl-in", "nothing", "--lsl-out", "none")
    _, err = process.communicate(timeout=60)
    assert process.returncode == 2
    assert "refused" in err and "bad.json" in err
