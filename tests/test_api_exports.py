"""Signed exports over the API and the CLI: GET /api/decoders/{id}/export?version=N,
/exports, /api/keys (and rotation), ``handtune export`` and ``handtune keys export``; each
export an audit row; a tampered store is not exported."""

from __future__ import annotations

import hashlib
import sqlite3

import httpx
import pytest

from handtune.api import Settings
from handtune.api.server import serve_in_thread
from handtune.cli import main
from handtune.runtime import Runtime, UnitError, read_unit
from handtune.runtime.ed25519 import public_keys_from_pem
from handtune.store import Store
from runtime_support import REASON, make_store


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("api-exports")
    store, ident, version, _ = make_store(tmp)
    store.close()
    return tmp / "data", ident, version


@pytest.fixture()
def client(prepared):
    data_dir = prepared[0]
    settings = Settings(data_dir=data_dir, port=0, job_executor="thread", live=False,
                        frontend_dir=None)
    with serve_in_thread(settings) as running, \
            httpx.Client(base_url=running.url, headers=running.headers, timeout=60) as c:
        yield c


def test_signed_export_keys_and_listing(client, prepared):
    _, ident, version = prepared
    r = client.get(f"/api/decoders/{ident}/export", params={"version": version})
    assert r.status_code == 200, r.text
    assert f"{ident}-v{version}.unit.json" in r.headers["content-disposition"]
    unit = r.content
    keys = client.get("/api/keys").json()
    assert len(keys["keys"]) >= 1 and keys["keys"][-1]["current"]
    pem = client.get("/api/keys", params={"format": "pem"}).text
    content = read_unit(unit, public_keys_from_pem(pem))
    assert content["parameters"]["version"] == version
    assert content["approval"] == {"by": "dr-smith", "source": "api", "reason": REASON,
                                   "time": content["approval"]["time"]}
    assert content["export"]["by"] == "admin"
    head = client.get("/api/audit/head").json()
    assert content["audit"]["chain_head"]["seq"] <= head["seq"]

    listed = client.get(f"/api/decoders/{ident}/exports").json()
    mine = [e for e in listed if e["sha256"] == hashlib.sha256(unit).hexdigest()]
    assert len(mine) == 1
    assert mine[0]["version"] == version and mine[0]["by"] == "admin"
    assert mine[0]["key_id"] == keys["current"] and mine[0]["bytes"] == len(unit)
    rows = client.get("/api/audit", params={"decoder": ident}).json()
    rows = rows["rows"] if isinstance(rows, dict) else rows
    assert any(row["path"] == "decoder.export" and row["id"] == mine[0]["audit_id"]
               for row in rows)
    assert client.get("/api/audit/verify").json()["ok"]

    # Without a version: the portable decoder document, as before.
    plain = client.get(f"/api/decoders/{ident}/export").json()
    assert plain["format"] == "handtune-decoder" and plain["exported_from"] == ident

    r = client.get(f"/api/decoders/{ident}/export", params={"version": 99})
    assert r.status_code == 404 and "v99" in r.json()["detail"]
    r = client.get(f"/api/decoders/{ident}/export", params={"version": 0})
    assert r.status_code == 422 and "version" in r.text
    r = client.get("/api/decoders/dec-nope/exports")
    assert r.status_code == 404


def test_rotation_keeps_old_exports_verifiable(client, prepared):
    _, ident, version = prepared
    old = client.get(f"/api/decoders/{ident}/export", params={"version": version}).content
    before = client.get("/api/keys").json()["current"]
    r = client.post("/api/keys/rotate")
    assert r.status_code == 200, r.text
    after = r.json()["current"]
    assert after != before
    new = client.get(f"/api/decoders/{ident}/export", params={"version": version}).content
    every = public_keys_from_pem(client.get("/api/keys", params={"format": "pem"}).text)
    assert read_unit(old, every)["audit"] and read_unit(new, every)["audit"]
    current_only = [k["pem"] for k in client.get("/api/keys").json()["keys"] if k["current"]]
    with pytest.raises(UnitError, match="not by the given key"):
        read_unit(old, public_keys_from_pem(current_only[0]))
    listed = client.get(f"/api/decoders/{ident}/exports").json()
    assert {before, after} <= {e["key_id"] for e in listed}


def test_cli_export_and_keys(prepared, tmp_path, capsys):
    data_dir, ident, version = prepared
    out = tmp_path / "unit.json"
    assert main(["export", ident, "--version", str(version), "-o", str(out),
                 "--data-dir", str(data_dir)]) == 0
    assert main(["keys", "export", "--all", "-o", str(tmp_path / "pub.pem"),
                 "--data-dir", str(data_dir)]) == 0
    runtime = Runtime.load(out, tmp_path / "pub.pem")
    assert runtime.info["export"]["source"] == "cli"
    assert runtime.info["export"]["by"].startswith("cli:")
    capsys.readouterr()
    assert main(["export", ident, "--version", "77", "-o", str(tmp_path / "x.json"),
                 "--data-dir", str(data_dir)]) == 2
    assert "v77" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_a_version_that_differs_from_its_seal_is_not_exported(tmp_path, capsys):
    store, ident, version, _ = make_store(tmp_path)
    store.close()
    db = sqlite3.connect(tmp_path / "data" / "handtune.db")
    db.execute("UPDATE param_versions SET reason = 'edited behind the store' "
               "WHERE decoder_id = ? AND version = ?", (ident, version))
    db.commit()
    db.close()
    store = Store(tmp_path / "data")
    try:
        from handtune.errors import Refused
        from handtune.unit_export import export_unit

        with pytest.raises(Refused, match="does not match its seal"):
            export_unit(store, ident, version, actor="x", source="api")
        assert not [r for r in store.audit(decoder=ident) if r["path"] == "decoder.export"]
    finally:
        store.close()


def test_the_report_lists_what_went_home(tmp_path):
    from handtune.report import collect, render_html, render_pdf
    from handtune.unit_export import export_unit

    store, ident, version, _ = make_store(tmp_path)
    try:
        data = export_unit(store, ident, version, actor="dr-smith", user="dr-smith",
                           source="page")
        report = collect(store, ident, evaluation=None, evaluation_note="not evaluated")
        html = render_html(report)
        assert "Signed exports (taken home)" in html
        assert hashlib.sha256(data).hexdigest()[:16] in html
        assert render_pdf(report).startswith(b"%PDF")
    finally:
        store.close()
    bare, ident2, _, _ = make_store(tmp_path / "bare")
    try:  # no export: no section
        assert "Signed exports" not in render_html(collect(bare, ident2, evaluation=None))
    finally:
        bare.close()
