"""The constrained optimiser on real surface EMG (NinaPro DB1 S1-S3, issues 17 and 25): intended
RMSE within 5 % of the KF's must hold on the untouched test trials of every subject under the
honest nested protocol. Judged on the tuning trials alone (before issue 25) it did not on S3
(the inner tuning quarter of the trials rewarded a point that was +11 % on the test half); the
cross-validated bound (the default) holds it on all three. Tuned on the decoder's own
training trials (``nested_tuning="training"``) with the point prediction, the proposals also
cut unintended movement on every subject. Skipped without ../shared/data."""

from __future__ import annotations

import pytest

from conftest import require_ninapro
from handtune.evaluate import evaluate_session
from handtune.importers import import_ninapro

pytestmark = pytest.mark.realdata
SUBJECTS = ("S1", "S2", "S3")


@pytest.fixture(scope="module")
def sessions():
    root = require_ninapro()
    return {s: import_ninapro(root / f"{s}_A1_E1.mat") for s in SUBJECTS}


def test_the_constraint_holds_on_the_scored_trials_of_every_subject(sessions):
    met = {}
    for subject, session in sessions.items():
        result = evaluate_session(session, protocol="nested", max_intended_increase=0.05)
        c = result["okf"]["constraint"]
        assert c["max_intended_increase"] == 0.05
        assert c["met"], subject  # on the tuning trials it always holds here
        kf = result["kf"]["intended_rmse"]
        assert c["met_on_scored"] == (result["okf"]["intended_rmse"] <= 1.05 * kf)
        met[subject] = c["met_on_scored"]
        # Issue 25: the cross-validated bound keeps it on the test trials too; it reports
        # its prediction with the interval, and every cued direction stays reachable.
        assert c["criterion"] == "cv-bound" and c["predicted"]["interval"][1] <= 0.05, subject
        assert result["okf"]["reachable"], subject
        # Never predicted worse than the KF on unintended movement unless flagged.
        assert c["fallback"] == "no-unintended-cut" or c["predicted"]["unintended_change"] < 0
    assert all(met.values()), met


def test_tuned_on_the_training_trials_the_limit_holds_and_unintended_movement_falls(sessions):
    cuts = {}
    for subject, session in sessions.items():
        result = evaluate_session(session, protocol="nested", max_intended_increase=0.05,
                                  stages=("latch", "competition"), criterion="cv",
                                  nested_tuning="training")
        okf, kf = result["okf"], result["kf"]
        c = okf["constraint"]
        assert c["met"] and c["fallback"] is None, subject
        assert c["predicted"]["intended_change"] <= 0.05, subject
        assert okf["intended_rmse"] <= 1.05 * kf["intended_rmse"], subject  # measured, test
        assert okf["reachable"], subject
        cuts[subject] = 1 - okf["unintended_rmse"] / kf["unintended_rmse"]
    # Measured 17 %, 25 % and 12 % (S1-S3); the inner decoder's default gives about none.
    assert all(cut > 0.05 for cut in cuts.values()), cuts


def test_paper_protocol_meets_the_constraint_where_it_tunes(sessions):
    for subject, session in sessions.items():
        result = evaluate_session(session, protocol="paper", max_intended_increase=0.05)
        c = result["okf"]["constraint"]
        assert c["met"] and c["met_on_scored"], subject  # tuned on the scored trials
        assert result["okf"]["intended_rmse"] <= 1.05 * result["kf"]["intended_rmse"]
