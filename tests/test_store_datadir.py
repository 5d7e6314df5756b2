"""handtune.store.datadir through the ``handtune`` command: a store that must not forget it
existed (issue 30, item 7) and commands run from the wrong folder (issue 27, item 4).

A data directory whose audit key outlived its database, or whose sealed database lost its
key, refuses ``handtune serve`` naming both files until an admin runs ``handtune audit
new-store`` / ``new-key``; every command that reads a store refuses a directory without one
(exit status 2, naming the path) and creates nothing."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from handtune.cli import main
from handtune.store import Store
from handtune.store.seal_key import key_id

DEADLINE_S = 120.0  # a refused start takes seconds; a start that goes on is killed then


def _cli(*args: str, cwd: Path | None = None, env: dict | None = None,
         stdin: str = "") -> subprocess.CompletedProcess:
    environment = {k: v for k, v in os.environ.items()
                   if k not in ("HANDTUNE_DATA_DIR", "HANDTUNE_AUDIT_KEY_FILE")}
    return subprocess.run([sys.executable, "-m", "handtune.cli", *args], capture_output=True,
                          text=True, cwd=cwd, env={**environment, **(env or {})}, input=stdin,
                          timeout=DEADLINE_S, check=False)


def _serve(data: Path) -> tuple[int, str, str]:
    """``handtune serve`` on ``data``: its exit status and output, or, when it went on to
    serve (it printed the address), -1 after it was stopped."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "handtune.cli", "serve", "--data-dir", str(data), "--port", "0",
         "--viser-port", "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    watchdog = threading.Timer(DEADLINE_S, proc.kill)
    watchdog.start()
    try:
        out = []
        for line in proc.stdout:  # ends when the process exits
            out.append(line)
            if "open the dashboard" in line:  # it started: the refusal is missing
                proc.kill()
                proc.wait()
                return -1, "".join(out), proc.stderr.read()
        return proc.wait(), "".join(out), proc.stderr.read()
    finally:
        watchdog.cancel()
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _files(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def test_a_key_without_its_database_refuses_to_start_until_a_new_store_is_made(tmp_path):
    data = tmp_path / "data"
    Store(data).close()
    key = (data / "audit.key").read_text()
    for path in data.glob("handtune.db*"):  # the server stopped, the database gone
        path.unlink()
    before = _files(data)

    code, out, err = _serve(data)
    assert code == 2, (code, out, err)
    assert str(data / "audit.key") in err and str(data / "handtune.db") in err
    assert "handtune audit new-store" in err and out == ""
    assert _files(data) == before  # no database, no token, no new admin
    verify = _cli("audit", "verify", "--data-dir", str(data))
    assert verify.returncode == 2 and str(data / "audit.key") in verify.stderr
    assert _cli("users", "list", "--data-dir", str(data)).returncode == 2
    assert _files(data) == before

    made = _cli("audit", "new-store", "--data-dir", str(data), "--reason", "disk failed")
    assert made.returncode == 0, made.stderr
    [kept] = data.glob("audit.key.lost-*")
    assert kept.read_text() == key  # the old key is kept for a database found later
    assert (data / "audit.key").read_text() != key
    report = _cli("audit", "verify", "--data-dir", str(data), "--json")
    assert report.returncode == 0, report.stdout
    assert json.loads(report.stdout)["audit_rows"] == 1  # the new trail records the loss
    store = Store(data)
    try:
        [event] = store.audit(kind="event")
        assert (event["path"], event["source"], event["reason"]) == (
            "audit.new_store", "cli", "disk failed")
        assert event["actor"].startswith("cli:")
        assert event["old"] == {"key_id": key_id(bytes.fromhex(key.strip())),
                                "key_file": str(kept)}
    finally:
        store.close()
    again = _cli("audit", "new-store", "--data-dir", str(data), "--reason", "again")
    assert again.returncode == 2 and "no store was lost" in again.stderr


def test_a_sealed_database_without_its_key_refuses_to_start_until_a_new_key(tmp_path):
    data = tmp_path / "data"
    Store(data).close()
    (data / "audit.key").unlink()

    code, out, err = _serve(data)
    assert code == 2, (code, out, err)
    assert str(data / "audit.key") in err and str(data / "handtune.db") in err
    assert "handtune audit new-key" in err
    assert not (data / "audit.key").exists()  # never silently replaced
    assert _cli("users", "list", "--data-dir", str(data)).returncode == 2
    verify = _cli("audit", "verify", "--data-dir", str(data))  # it says what is wrong
    assert verify.returncode == 1 and "[key:missing]" in verify.stdout
    assert "handtune audit new-key" in verify.stdout

    adopted = _cli("audit", "new-key", "--data-dir", str(data), "--reason", "key lost")
    assert adopted.returncode == 0, adopted.stderr
    assert "acknowledged 1 problem(s): key:missing" in adopted.stdout
    assert _cli("audit", "verify", "--data-dir", str(data)).returncode == 0
    store = Store(data)  # it opens again
    try:
        assert [(e["path"], e["new"]["acknowledged"]) for e in store.audit(kind="event")] == [
            ("audit.new_key", ["key:missing"])]
    finally:
        store.close()
    again = _cli("audit", "new-key", "--data-dir", str(data), "--reason", "again")
    assert again.returncode == 2 and "nothing to replace" in again.stderr


READERS = (
    ("users", "list"),
    ("users", "add", "bo", "--role", "viewer", "--password-stdin"),
    ("users", "disable", "bo"),
    ("users", "enable", "bo"),
    ("users", "passwd", "bo", "--password-stdin"),
    ("audit", "verify"),
    ("audit", "head"),
    ("audit", "new-key", "--reason", "x"),
)


def test_store_reading_commands_refuse_a_folder_without_a_store(tmp_path, monkeypatch, capsys):
    folder = tmp_path / "elsewhere"
    folder.mkdir()
    monkeypatch.chdir(folder)
    monkeypatch.delenv("HANDTUNE_AUDIT_KEY_FILE", raising=False)
    for argv in READERS:
        for extra, env, named in (
                ((), None, folder / "sessions"),
                (("--data-dir", "mine"), None, folder / "mine"),
                ((), str(tmp_path / "from-env"), tmp_path / "from-env")):
            if env is None:
                monkeypatch.delenv("HANDTUNE_DATA_DIR", raising=False)
            else:
                monkeypatch.setenv("HANDTUNE_DATA_DIR", env)
            monkeypatch.setattr("sys.stdin", io.StringIO("a long enough password\n"))
            assert main([*argv, *extra]) == 2, argv
            err = capsys.readouterr().err
            assert err.startswith("handtune: error: ") and str(named) in err, (argv, err)
            assert "no handtune store here" in err
    assert _files(tmp_path) == ["elsewhere"]  # nothing was created anywhere


def test_the_data_dir_variable_points_commands_at_a_store(tmp_path):
    data = tmp_path / "store"
    Store(data).close()
    folder = tmp_path / "elsewhere"
    folder.mkdir()
    env = {"HANDTUNE_DATA_DIR": str(data)}
    added = _cli("users", "add", "ana", "--role", "clinician", "--password-stdin", cwd=folder,
                 env=env, stdin="ana's password\n")
    assert added.returncode == 0, added.stderr
    listed = _cli("users", "list", cwd=folder, env=env)
    assert listed.returncode == 0 and listed.stdout.splitlines()[1].split()[0] == "ana"
    assert _cli("audit", "verify", cwd=folder, env=env).returncode == 0
    # --data-dir wins over the variable
    other = _cli("users", "list", "--data-dir", str(tmp_path / "none"), cwd=folder, env=env)
    assert other.returncode == 2 and str(tmp_path / "none") in other.stderr
    assert _files(folder) == []


@pytest.mark.parametrize("command", ["users", "audit"])
def test_the_real_entry_point_refuses_too(tmp_path, command):
    argv = ("users", "list") if command == "users" else ("audit", "verify")
    done = _cli(*argv, cwd=tmp_path)
    assert done.returncode == 2 and str(tmp_path / "sessions") in done.stderr
    assert _files(tmp_path) == []


def test_a_store_opened_only_to_read_is_never_made(tmp_path):
    from handtune.store import NoStore

    with pytest.raises(NoStore, match="no handtune store here"):
        Store(tmp_path / "none", create=False)
    assert _files(tmp_path) == []
    Store(tmp_path / "made").close()  # the default makes one (the server, the demo)
    Store(tmp_path / "made", create=False).close()
    assert {"made/handtune.db", "made/audit.key"} <= set(_files(tmp_path))
