"""``handtune users``: add, list, disable, enable and passwd in a data directory, each audited
with source ``cli``; refusals are messages with exit status 2."""

from __future__ import annotations

import io

import pytest

from handtune.cli import main
from handtune.passwords import verify_password
from handtune.store import Store


def run(capsys, monkeypatch, *argv: str, stdin: str = "") -> tuple[int, str, str]:
    monkeypatch.setattr("sys.stdin", io.StringIO(stdin))
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_users_commands(tmp_path, capsys, monkeypatch):
    data = str(tmp_path / "data")
    Store(data).close()  # a store, as `handtune serve` or `handtune demo` makes it
    assert run(capsys, monkeypatch, "users", "list", "--data-dir", data)[1] == (
        "no accounts yet (the first `handtune serve` makes admin)\n")
    code, out, _ = run(capsys, monkeypatch, "users", "add", "ana", "--role", "clinician",
                       "--password-stdin", "--data-dir", data, stdin="ana's password\n")
    assert (code, out) == (0, "added ana (clinician)\n")
    code, out, _ = run(capsys, monkeypatch, "users", "list", "--data-dir", data)
    lines = out.splitlines()
    assert lines[0].split() == ["USER", "ROLE", "STATE", "PASSWORD", "TOKENS", "CREATED"]
    assert lines[1].split()[:5] == ["ana", "clinician", "enabled", "set", "0"]
    code, _, err = run(capsys, monkeypatch, "users", "add", "ana", "--role", "viewer",
                       "--password-stdin", "--data-dir", data, stdin="another password\n")
    assert (code, err) == (2, "handtune: error: user 'ana' already exists\n")
    code, _, err = run(capsys, monkeypatch, "users", "add", "bo", "--role", "viewer",
                       "--password-stdin", "--data-dir", data, stdin="short\n")
    assert (code, err) == (2, "handtune: error: password: at least 10 characters (got 5)\n")
    code, _, err = run(capsys, monkeypatch, "users", "add", "bo", "--role", "viewer",
                       "--data-dir", data)  # no terminal and no --password-stdin
    assert code == 2 and "pass --password-stdin" in err
    with pytest.raises(SystemExit):
        main(["users", "add", "bo", "--role", "root", "--data-dir", data])
    capsys.readouterr()

    code, out, _ = run(capsys, monkeypatch, "users", "passwd", "ana", "--password-stdin",
                       "--data-dir", data, stdin="ana's new password\n")
    assert (code, out) == (0, "ana: password set (its browser sessions ended)\n")
    code, out, _ = run(capsys, monkeypatch, "users", "disable", "ana", "--data-dir", data)
    assert out == "ana: disabled (its sessions ended, its tokens refused)\n"
    assert run(capsys, monkeypatch, "users", "disable", "zed", "--data-dir", data)[2] == (
        "handtune: error: user 'zed' not found\n")
    assert run(capsys, monkeypatch, "users", "enable", "ana", "--data-dir", data)[1] == (
        "ana: enabled\n")

    store = Store(data)
    try:
        assert verify_password(store.users.password_hash("ana"), "ana's new password")
        assert not verify_password(store.users.password_hash("ana"), "ana's password")
        events = store.audit(kind="event")
        assert [(e["path"], e["source"], e["user"]) for e in events] == [
            ("users.add", "cli", None), ("users.password", "cli", None),
            ("users.disabled", "cli", None), ("users.disabled", "cli", None)]
        assert all(e["actor"].startswith("cli:") for e in events)
        assert [(e["old"], e["new"]) for e in events[2:]] == [(False, True), (True, False)]
        assert store.verify_audit()["ok"] is True
    finally:
        store.close()
