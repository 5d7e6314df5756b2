"""handtune.params: the clinician's parameter model — its bounds (what ``GET /api/limits``
reports), validation that names the field, construction from JSON objects and from arrays,
partial updates, leaves and diffs, the training defaults."""

from __future__ import annotations

import math

import numpy as np
import pytest

from evaluate_support import make_eval_session
from handtune.decoder import Decoder
from handtune.params import (
    GAIN_MAX,
    THRESHOLD_MAX,
    DofParams,
    Pair,
    ParamsError,
    ParamSet,
    defaults_for,
    diff,
    dof_from_dict,
    from_arrays,
    limits,
    params_from_dicts,
    patched,
    with_arrays,
)

NAMES = ("thumb_flex", "thumb_abd", "index_flex")


def dof(name: str, t=(0.2, 0.2), g=(1.0, 1.0), mode="position", enabled=True) -> dict:
    return {"name": name, "threshold": {"pos": t[0], "neg": t[1]},
            "gain": {"pos": g[0], "neg": g[1]}, "mode": mode, "enabled": enabled}


@pytest.fixture()
def current() -> ParamSet:
    return params_from_dicts(3, [dof("thumb_flex", (0.1, 0.3), (1.5, 0.5)),
                                 dof("thumb_abd", mode="velocity"),
                                 dof("index_flex", enabled=False)], NAMES)


def refused(path: str, match: str, call, *args) -> None:
    """``call(*args)`` raises a ParamsError naming ``path`` first, with ``match`` in it."""
    with pytest.raises(ParamsError, match=match) as info:
        call(*args)
    assert info.value.path == path, str(info.value)
    assert str(info.value).startswith(f"{path}: ")


# -- the bounds ---------------------------------------------------------------------------------
def test_limits_report_thresholds_in_0_to_095_exclusive_and_gains_in_0_to_10():
    out = limits()
    assert out["threshold"] == {"min": 0.0, "max": 0.95, "max_exclusive": True, "default": 0.2}
    assert out["gain"] == {"min": 0.0, "max": 10.0, "max_exclusive": False, "default": 1.0}
    assert out["modes"][:2] == ["position", "velocity"] and out["default_mode"] == "position"
    assert out["directions"] == ["pos", "neg"]
    assert (THRESHOLD_MAX, GAIN_MAX) == (0.95, 10.0)


@pytest.mark.parametrize("field, value, ok", [
    ("threshold", 0.0, True), ("threshold", 0.9499, True), ("threshold", 0.95, False),
    ("threshold", -1e-9, False), ("gain", 0.0, True), ("gain", 10.0, True),
    ("gain", 10.000001, False), ("gain", -1e-9, False),
])
def test_validation_keeps_exactly_the_reported_bounds(field, value, ok):
    bound = limits()[field]
    inside = bound["min"] <= value and (value < bound["max"] if bound["max_exclusive"]
                                        else value <= bound["max"])
    assert inside == ok  # the case list agrees with what limits() reports
    item = dof("thumb_flex")
    item[field] = {"pos": value, "neg": 0.5}
    if ok:
        assert getattr(dof_from_dict("dofs[0]", item), field) == Pair(value, 0.5)
    else:
        refused(f"dofs[0].{field}.pos", "must be", dof_from_dict, "dofs[0]", item)


# -- patched ------------------------------------------------------------------------------------
def test_patched_merges_one_dof_and_keeps_the_rest(current):
    new = patched(current, "thumb_flex", {"threshold": {"neg": 0.35}, "mode": "velocity"}, 4)
    assert new.version == 4
    assert new.dofs[0] == DofParams("thumb_flex", Pair(0.1, 0.35), Pair(1.5, 0.5), "velocity")
    assert new.dofs[1:] == current.dofs[1:]
    assert current.dofs[0].threshold == Pair(0.1, 0.3)  # frozen: the old version is intact
    assert diff(current, new) == [("thumb_flex.threshold.neg", 0.3, 0.35),
                                  ("thumb_flex.mode", "position", "velocity")]


@pytest.mark.parametrize("dof_name, patch, path, match", [
    ("pinky", {"threshold": {"pos": 0.3}}, "dof", "unknown DOF 'pinky'"),
    ("thumb_flex", {"treshold": {"pos": 0.3}}, "treshold", "unknown field"),
    ("thumb_flex", {"threshold": 0.3}, "threshold", r"expected an object \{pos\?, neg\?\}"),
    ("thumb_flex", {"gain": {"up": 1}}, "gain.up", "unknown field"),
    ("thumb_flex", {"threshold": {"pos": 1.0}}, "threshold.pos", "must be < 0.95, got 1.0"),
    ("thumb_flex", {"threshold": {"neg": -0.1}}, "threshold.neg", "must be >= 0, got -0.1"),
    ("thumb_flex", {"gain": {"pos": 11}}, "gain.pos", "must be <= 10.0, got 11.0"),
    ("thumb_flex", {"gain": {"neg": math.nan}}, "gain.neg", "must be finite"),
    ("thumb_flex", {"gain": {"neg": math.inf}}, "gain.neg", "must be finite"),
    ("thumb_flex", {"gain": {"pos": True}}, "gain.pos", "expected a number, got bool"),
    ("thumb_flex", {"threshold": {"pos": "0.3"}}, "threshold.pos", "expected a number, got str"),
    ("thumb_flex", {"mode": "turbo"}, "mode", "expected one of"),
    ("index_flex", {"enabled": "yes"}, "enabled", "expected true or false"),
])
def test_patched_refusals_name_the_field_as_the_patch_has_it(current, dof_name, patch, path,
                                                              match):
    refused(path, match, patched, current, dof_name, patch, 4)


# -- params_from_dicts --------------------------------------------------------------------------
def test_params_from_dicts_takes_any_order_and_returns_the_decoders():
    items = [dof("index_flex", enabled=False), dof("thumb_flex", (0.0, 0.94)),
             dof("thumb_abd", g=(0.0, 10.0))]
    out = params_from_dicts(7, items, NAMES)
    assert out.version == 7 and out.names == NAMES
    assert out.dofs[0].threshold == Pair(0.0, 0.94) and out.dofs[1].gain == Pair(0.0, 10.0)
    assert not out.dofs[2].enabled
    bare = params_from_dicts(1, [{"name": n, "threshold": {"pos": 0.2, "neg": 0.2},
                                  "gain": {"pos": 1, "neg": 1}} for n in NAMES], NAMES)
    assert {(d.mode, d.enabled) for d in bare.dofs} == {("position", True)}  # the defaults
    assert isinstance(bare.dofs[0].gain.pos, float)


@pytest.mark.parametrize("edit, path, match", [
    (lambda items: {"dofs": items}, "dofs", "expected an array"),
    (lambda items: "thumb_flex", "dofs", "expected an array"),
    (lambda items: items[:2], "dofs", "missing DOF 'index_flex'"),
    (lambda items: [*items, items[0]], "dofs[3].name", "given twice"),
    (lambda items: [{**items[0], "name": "pinky"}, *items[1:]], "dofs[0].name",
     "unknown DOF 'pinky'"),
    (lambda items: [items[0], 5, items[2]], "dofs[1]", "expected an object"),
    (lambda items: [{k: v for k, v in items[0].items() if k != "gain"}, *items[1:]],
     "dofs[0].gain", "missing"),
    (lambda items: [items[0], {**items[1], "colour": "red"}, items[2]], "dofs[1].colour",
     "unknown field"),
    (lambda items: [items[0], items[1], {**items[2], "threshold": {"pos": 0.2}}],
     "dofs[2].threshold.neg", "missing"),
    (lambda items: [items[0], items[1], {**items[2], "threshold": {"pos": 0.2, "neg": 0.2,
                                                                  "up": 0}}],
     "dofs[2].threshold.up", "unknown field"),
    (lambda items: [items[0], {**items[1], "gain": {"pos": 12, "neg": 1}}, items[2]],
     "dofs[1].gain.pos", "must be <= 10.0"),
    (lambda items: [{**items[0], "name": 3}, *items[1:]], "dofs[0].name", "expected a string"),
])
def test_params_from_dicts_refusals_name_the_field(edit, path, match):
    items = [dof(n) for n in NAMES]
    refused(path, match, params_from_dicts, 1, edit(items), NAMES)


# -- from_arrays, with_arrays, arrays -----------------------------------------------------------
def test_from_arrays_round_trips_through_arrays():
    thresholds = np.array([[0.1, 0.2], [0.0, 0.9], [0.5, 0.05]])
    gains = np.array([[1.0, 2.0], [0.0, 10.0], [3.0, 0.5]])
    out = from_arrays(2, NAMES, thresholds, gains, enabled=[True, True, False],
                      modes=["position", "velocity", "position"])
    assert out.version == 2 and out.names == NAMES
    t, g, enabled, modes = out.arrays()
    np.testing.assert_array_equal(t, thresholds)
    np.testing.assert_array_equal(g, np.where([[1], [1], [0]], gains, 0.0))  # disabled: 0
    assert enabled.tolist() == [True, True, False] and modes == ("position", "velocity",
                                                                 "position")
    assert out.dofs[2].gain == Pair(3.0, 0.5)  # the stored gain survives the switch
    plain = from_arrays(1, NAMES, thresholds, gains)
    assert all(d.enabled and d.mode == "position" for d in plain.dofs)


@pytest.mark.parametrize("thresholds, gains, path, match", [
    (np.zeros((2, 2)), np.ones((3, 2)), "thresholds", r"expected shape \(3, 2\)"),
    (np.zeros((3, 2)), np.ones((3, 3)), "thresholds", r"expected shape \(3, 2\)"),
    (np.zeros(6), np.ones((3, 2)), "thresholds", r"expected shape \(3, 2\)"),
    (np.array([[0.1, 0.2], [0.3, 0.95], [0.0, 0.0]]), np.ones((3, 2)),
     "dofs[1].threshold.neg", "must be < 0.95, got 0.95"),
    (np.zeros((3, 2)), np.array([[1.0, 1.0], [1.0, 1.0], [-0.5, 1.0]]),
     "dofs[2].gain.pos", "must be >= 0"),
    (np.array([[np.nan, 0.2], [0.3, 0.3], [0.0, 0.0]]), np.ones((3, 2)),
     "dofs[0].threshold.pos", "must be finite"),
])
def test_from_arrays_validates_shape_and_values(thresholds, gains, path, match):
    refused(path, match, from_arrays, 1, NAMES, thresholds, gains)


def test_from_arrays_refuses_an_unknown_mode():
    with pytest.raises(ParamsError, match="expected one of") as info:
        from_arrays(1, NAMES, np.zeros((3, 2)), np.ones((3, 2)),
                    modes=["position", "turbo", "position"])
    assert info.value.path == "dofs[1].mode"


def test_with_arrays_keeps_modes_switches_and_version(current):
    thresholds, gains = np.full((3, 2), 0.4), np.full((3, 2), 2.5)
    new = with_arrays(current, thresholds, gains)
    assert new.version == current.version
    assert [(d.mode, d.enabled) for d in new.dofs] == [(d.mode, d.enabled) for d in current.dofs]
    assert all(d.threshold == Pair(0.4, 0.4) and d.gain == Pair(2.5, 2.5) for d in new.dofs)


# -- leaves, diff, to_dict ----------------------------------------------------------------------
def test_leaves_and_to_dict(current):
    leaves = current.leaves()
    for name in NAMES:  # six leaves per DOF at least (the output stages may add some)
        assert {f"{name}.{leaf}" for leaf in ("threshold.pos", "threshold.neg", "gain.pos",
                                              "gain.neg", "mode", "enabled")} <= set(leaves)
    assert all(path.split(".")[0] in NAMES for path in leaves)
    assert leaves["thumb_flex.threshold.neg"] == 0.3 and leaves["thumb_flex.gain.pos"] == 1.5
    assert leaves["thumb_abd.mode"] == "velocity" and leaves["index_flex.enabled"] is False
    data = current.to_dict()
    assert data["version"] == 3
    assert params_from_dicts(3, data["dofs"], NAMES) == current


def test_diff_lists_every_changed_leaf_in_dof_order(current):
    new = patched(patched(current, "index_flex", {"enabled": True, "gain": {"pos": 2}}, 4),
                  "thumb_flex", {"threshold": {"pos": 0.0}}, 5)
    assert diff(current, new) == [("thumb_flex.threshold.pos", 0.1, 0.0),
                                  ("index_flex.gain.pos", 1.0, 2.0),
                                  ("index_flex.enabled", False, True)]
    assert diff(current, current) == []


# -- the training defaults ----------------------------------------------------------------------
def test_defaults_for_a_decoder_follow_what_training_cued():
    session = make_eval_session(n_dofs=3, reps=2, n_channels=12, hold_s=1.0, rest_s=1.0,
                                never_cued=(2,), one_way=(1,))
    decoder = Decoder(channels=8).fit(session)
    out = defaults_for(decoder)
    assert out.version == 1 and out.names == tuple(decoder.dof_names_)
    assert all(d.threshold == Pair(0.2, 0.2) and d.mode == "position" for d in out.dofs)
    assert [d.gain for d in out.dofs] == [Pair(1.0, 1.0), Pair(1.0, 0.0), Pair(0.0, 0.0)]
    assert [d.enabled for d in out.dofs] == [True, True, False]  # never cued: off
