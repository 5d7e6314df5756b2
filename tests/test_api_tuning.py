"""The API's tuning fields of issue 17: ``objective``, ``stages`` and ``max_intended_increase``
in optimise and frontier requests and the evaluation, the stage fields of the parameter model,
and the modes and bounds ``GET /api/limits`` gives the page."""

from __future__ import annotations

import httpx
import pytest

from handtune.api.server import serve_in_thread
from test_api import _settings, train, upload, wait_job


@pytest.fixture(scope="module")
def session_bytes(tmp_path_factory) -> bytes:
    from handtune.simulate import simulate_session

    path = tmp_path_factory.mktemp("sim") / "s.npz"
    simulate_session("amputee-emg", seed=2, trials=4, hold_s=1.0).save(path)
    return path.read_bytes()


@pytest.fixture(scope="module")
def served(tmp_path_factory, session_bytes):
    with serve_in_thread(_settings(tmp_path_factory.mktemp("data"))) as running, \
            httpx.Client(base_url=running.url, headers=running.headers, timeout=120) as client:
        r = upload(client, session_bytes)
        assert r.status_code == 201, r.text
        decoder = train(client, r.json()["id"], channels=24)
        yield client, decoder["id"]


def test_optimise_with_objective_stages_and_constraint(served):
    c, did = served
    r = c.post(f"/api/decoders/{did}/optimize", json={
        "mode": "per_dof", "objective": "per-dof", "stages": ["latch", "competition"],
        "max_intended_increase": 0.05, "protocol": "nested"})
    assert r.status_code == 202, r.text
    job = wait_job(c, r.json()["id"], timeout=300)
    assert job["state"] == "done", job
    result = job["result"]
    assert result["objective_kind"] == "per-dof"
    assert set(result["stages"]) == {"latch", "competition"}
    constraint = result["constraint"]
    assert constraint["max_intended_increase"] == 0.05 and isinstance(constraint["met"], bool)
    assert {"met_on_scored", "intended_change_on_scored", "weights_tried"} <= set(constraint)
    assert result["okf"] == {"intended_weight": result["intended_weight"],
                             "constraint": constraint}
    assert result["intended_weight"] in constraint["weights_tried"]
    proposed = {d["name"]: d for d in result["dofs"]}
    for i, name in enumerate(proposed):
        assert proposed[name]["latch"] == result["stages"]["latch"][i]
        assert proposed[name]["competition"] == result["stages"]["competition"][i]
    # Applying it makes a version with the tuned stages; the evaluation scores them.
    r = c.post(f"/api/decoders/{did}/params/apply", json={"job": job["id"]})
    assert r.status_code == 200, r.text
    applied = r.json()["dofs"]
    assert [d["competition"] for d in applied] == result["stages"]["competition"]
    history = c.get(f"/api/decoders/{did}/params/history").json()
    paths = {ch["path"] for ch in history[-1]["changes"]}
    assert any(p.endswith(".competition") for p in paths) or not any(
        result["stages"]["competition"])
    e = c.get(f"/api/decoders/{did}/evaluation", params={
        "objective": "pooled", "max_intended_increase": 0.05, "max_points": 50})
    assert e.status_code == 200, e.text
    body = e.json()
    assert body["current"]["stages"]["competition"] == result["stages"]["competition"]
    assert body["current"]["unintended_rmse"] == pytest.approx(
        result["after"]["unintended_rmse"])
    assert set(body["objective"]) == {"kind", "intended_weight", "unintended_weight", "kf",
                                      "mkf", "current"}
    assert body["constraint"]["max_intended_increase"] == 0.05
    kf = body["kf"]["intended_rmse"]
    assert body["constraint"]["met"] == (body["current"]["intended_rmse"] <= 1.05 * kf)


def test_optimise_refuses_bad_tuning_fields(served):
    c, did = served
    for body in ({"objective": "median"}, {"stages": ["smoothing"]},
                 {"stages": ["latch", "latch"]}, {"max_intended_increase": -0.1},
                 {"mode": "uniform", "stages": ["latch"]}):
        r = c.post(f"/api/decoders/{did}/optimize", json=body)
        assert r.status_code == 422, (body, r.text)
    r = c.get(f"/api/decoders/{did}/evaluation", params={"objective": "median"})
    assert r.status_code == 422


def test_frontier_with_stages_and_objective(served):
    c, did = served
    r = c.post(f"/api/decoders/{did}/frontier", json={
        "weights": [1.0, 2.0], "objective": "per-dof", "stages": ["competition"]})
    assert r.status_code == 202, r.text
    job = wait_job(c, r.json()["id"], timeout=300)
    assert job["state"] == "done", job
    result = job["result"]
    assert result["objective_kind"] == "per-dof" and result["stages"] == ["competition"]
    assert all(set(p["stages"]) == {"competition"} for p in result["points"])
    r = c.post(f"/api/decoders/{did}/params/apply", json={"job": job["id"], "point": 1})
    assert r.status_code == 200
    assert [d["competition"] for d in r.json()["dofs"]] == \
        result["points"][1]["stages"]["competition"]


def test_frontier_compares_the_stages_curve(served):
    # issue 25: compare_stages adds a second curve, the same weights with the stages tuned
    c, did = served
    r = c.post(f"/api/decoders/{did}/frontier", json={
        "weights": [0.5, 2.0], "compare_stages": ["latch", "competition"]})
    assert r.status_code == 202, r.text
    job = wait_job(c, r.json()["id"], timeout=300)
    assert job["state"] == "done", job
    result = job["result"]
    assert result["compare_stages"] == ["latch", "competition"] and result["stages"] == []
    today, staged = result["points"], result["stages_points"]
    assert [p["intended_weight"] for p in staged] == [p["intended_weight"] for p in today]
    assert set(staged[0]) == set(today[0])
    assert all(p["stages"] is None for p in today)
    assert all(set(p["stages"]) == {"latch", "competition"} for p in staged)
    assert all(p["intended_rmse"] > 0 and p["unintended_rmse"] >= 0 for p in staged)
    # a point of the stages' curve applies with its stages: index len(points) + k
    r = c.post(f"/api/decoders/{did}/params/apply", json={"job": job["id"],
                                                          "point": len(today) + 1})
    assert r.status_code == 200, r.text
    dofs = r.json()["dofs"]
    assert [d["competition"] for d in dofs] == staged[1]["stages"]["competition"]
    assert [d["threshold"]["pos"] for d in dofs] == [t[0] for t in staged[1]["thresholds"]]
    rows = c.get("/api/audit", params={"decoder": did}).json()
    assert any("with stages" in (row.get("reason") or "") for row in rows)
    too_far = c.post(f"/api/decoders/{did}/params/apply",
                     json={"job": job["id"], "point": len(today) + len(staged)})
    assert too_far.status_code == 422 and "stages_points" in too_far.text
    for body in ({"compare_stages": ["latch", "latch"]}, {"compare_stages": ["brake"]}):
        r = c.post(f"/api/decoders/{did}/frontier", json=body)
        assert r.status_code == 422, (body, r.text)


def test_stage_fields_of_the_parameters(served):
    c, did = served
    base = f"/api/decoders/{did}/params"
    r = c.patch(f"{base}/middle_flex", json={"link": "index_flex", "lock": None,
                                             "latch": 25.0, "mode": "leaky", "leak": 2.0})
    assert r.status_code == 200, r.text
    middle = next(d for d in r.json()["dofs"] if d["name"] == "middle_flex")
    assert (middle["link"], middle["latch"], middle["mode"], middle["leak"]) == (
        "index_flex", 25.0, "leaky", 2.0)
    r = c.patch(f"{base}/index_flex", json={"link": "thumb_flex"})
    assert r.status_code == 422 and "follows another DOF" in r.text
    r = c.patch(f"{base}/middle_flex", json={"latch": 0})
    assert r.status_code == 422
    r = c.patch(f"{base}/middle_flex", json={"latch": None, "link": None, "mode": "latching"})
    assert r.status_code == 200
    middle = next(d for d in r.json()["dofs"] if d["name"] == "middle_flex")
    assert middle["latch"] is None and middle["link"] is None and middle["mode"] == "latching"
    current = c.get(base)
    put = c.put(base, json={"dofs": current.json()["dofs"]},
                headers={"If-Match": current.headers["etag"]})
    assert put.status_code == 200, put.text  # what GET gives, PUT takes back unchanged
    paths = [row["path"] for row in c.get("/api/audit", params={"decoder": did}).json()]
    assert "middle_flex.link" in paths and "middle_flex.latch" in paths


def test_limits_give_the_modes_and_stage_bounds():
    from handtune.api.routes.limits import get_limits

    limits = get_limits()
    assert limits["params"]["modes"] == ["position", "velocity", "leaky", "latching"]
    assert limits["params"]["latch"]["min_exclusive"] and limits["params"]["lock"]["min"] == -1
    assert limits["optimize"]["max_intended_increase"]["min"] == 0.0
