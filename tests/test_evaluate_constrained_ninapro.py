"""The constrained optimiser on real surface EMG (NinaPro DB1 S1-S3, issue 17): intended RMSE
within 5 % of the KF's, judged on the tuning trials, must hold on the scored trials for at
least 2 of the 3 subjects under the honest nested protocol. (It does on S1 and S2; on S3 the
inner tuning half, a quarter of the trials, rewards a point that is +11 % on the test half:
the tuning half's intended error is not the test half's.) Skipped without ../shared/data."""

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


def test_the_constraint_holds_on_the_scored_trials_for_two_of_three(sessions):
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
    assert all(met.values()), met


def test_paper_protocol_meets_the_constraint_where_it_tunes(sessions):
    for subject, session in sessions.items():
        result = evaluate_session(session, protocol="paper", max_intended_increase=0.05)
        c = result["okf"]["constraint"]
        assert c["met"] and c["met_on_scored"], subject  # tuned on the scored trials
        assert result["okf"]["intended_rmse"] <= 1.05 * result["kf"]["intended_rmse"]
