"""One simulated participant, three ways (issue 24): the offline session
(:func:`simulate_session`), a recording through the recording service on a virtual clock
(:class:`SignalService`, what ``POST /api/recordings`` runs) and the live cue follower behind
an LSL outlet (:class:`CueFollower`) are the same person mimicking the same cue; and one set of
training-session phases (:data:`handtune.movements.TRAINING`) is the default of the
simulator, the recording API and the page's limits."""

from __future__ import annotations

import inspect

import numpy as np

from handtune.api.routes.limits import get_limits
from handtune.api.routes.recordings import RecordRequest
from handtune.evaluate import TrialScorer, fit_on_split
from handtune.movements import TRAINING, movement_target
from handtune.session import load_session
from handtune.signals.acquisition import SignalService, wait_for
from handtune.signals.recording import RecordingConfig
from handtune.simulate import Participant, cue_trajectory, simulate_session
from handtune.simulate.mimic import CueFollower

SMALL = {"movements": ("thumb_flex+", "index_flex-", "wrist_pron+", "thumb_flex- index_flex-"),
         "trials": 3, "hold_s": 2.0, "rest_s": 1.0}


def _kf(session):
    decoder, _, test = fit_on_split(session, seed=0)
    scorer = TrialScorer(decoder, session, test)
    s = scorer.scores(scorer.kf_output())
    return np.array([s.intended_rmse, s.unintended_rmse])


def test_the_cue_follower_is_the_offline_response_frame_by_frame():
    p = Participant.from_preset("amputee-neural", 2)
    kinematics, bounds, labels = cue_trajectory(SMALL["movements"], 3, 2.0, 1.0)
    targets = np.stack([movement_target(label) for label in labels])
    times = (np.arange(len(kinematics)) + 0.5) / 30.0
    batch = p.respond(times, bounds, targets, seed=4)
    follower = CueFollower(p, seed=4)
    live = np.stack([follower.step(cue) for cue in kinematics])
    # The same draws in the same order; only the cue's interpolation between frames differs.
    assert np.max(np.abs(live - batch)) < 5e-3
    assert np.max(np.abs(batch)) > 0.5  # it moved
    other = np.stack([CueFollower(p, seed=5).step(cue) for cue in kinematics[:1]])
    assert other.shape == (1, 6)


def test_a_virtual_recording_is_the_offline_session_of_the_same_participant(tmp_path):
    svc = SignalService()
    out = {"session": str(tmp_path / "s.npz"), "raw": str(tmp_path / "r.npz")}
    spec = {"kind": "simulator", "preset": "amputee-emg", "seed": 3, "stream_seed": 0,
            "reaction_ticks": None, "correction": 0.3, "integral": 0.0}
    state = svc.record(spec, RecordingConfig(**SMALL), clock="virtual", out=out,
                       meta={"participant": "P"}, exclude=None, tmp_dir=str(tmp_path))
    assert wait_for(lambda: svc.recording(state["id"])["state"] in ("saved", "failed"), 120)
    recorded = load_session(out["session"])
    offline = simulate_session("amputee-emg", 3, trials=3, hold_s=2.0, rest_s=1.0,
                               movements=SMALL["movements"])
    assert np.array_equal(recorded.trial_bounds, offline.trial_bounds)
    assert np.max(np.abs(recorded.kinematics - offline.kinematics)) < 1e-9
    # Same features but where the cue's interpolation moved a value across the exact grid.
    close = np.isclose(recorded.features, offline.features, rtol=0.02, atol=0.5)
    assert close.mean() > 0.999
    a, b = _kf(recorded), _kf(offline)
    assert np.all(np.abs(a / b - 1) < 0.15), (a, b)  # the acceptance: within 15 %
    # The closed-loop participant of the task, shown the cue as the hand, was another person:
    # three times the cross-talk (issue 24). That is not what a recording gets.
    assert a[1] < 0.15


def test_one_set_of_training_phases():
    phases = {"trials": TRAINING.trials, "ramp_s": TRAINING.ramp_s,
              "hold_s": TRAINING.hold_s, "rest_s": TRAINING.rest_s}
    assert phases == {"trials": 4, "ramp_s": 0.7, "hold_s": 5.0, "rest_s": 2.0}  # sec. 2.5.1
    config = RecordingConfig()
    assert {k: getattr(config, k) for k in phases} == phases
    fields = RecordRequest.model_fields
    assert {k: fields[k].default for k in phases} == phases
    record = get_limits()["record"]
    assert {k: record[k]["default"] for k in phases} == phases
    defaults = inspect.signature(simulate_session).parameters
    assert {k: defaults[k].default for k in ("trials", "hold_s", "rest_s")} == {
        k: phases[k] for k in ("trials", "hold_s", "rest_s")}
    session = simulate_session("amputee-emg", 0, movements=("thumb_flex+",))
    window = session.trial_bounds[0, 1] - session.trial_bounds[0, 0]
    assert window == round(2 * 0.7 * 30) + round(5.0 * 30)
