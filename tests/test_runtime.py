"""handtune.runtime: numpy only, the signature checked against the given key, any changed
byte refused (by the runtime and by ``handtune verify``), another key's export refused, the
plain-Python Ed25519 against the ``cryptography`` package."""

from __future__ import annotations

import base64
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from handtune.cli import main
from handtune.runtime import Runtime, UnitError, ed25519, read_unit
from handtune.runtime.unit import canonical, document_bytes, signed_message
from handtune.store.signing_keys import KeyRing
from runtime_support import REASON, export_to, make_store


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("unit")
    store, ident, version, session = make_store(tmp)
    path, key = export_to(store, ident, version, tmp / "unit.json")
    store.close()
    return path, key, ident, version, session


def test_the_runtime_imports_only_numpy():
    code = ("import sys, handtune.runtime\n"
            "third = sorted({m.split('.')[0] for m in sys.modules if not m.startswith('_')}"
            " - set(sys.stdlib_module_names))\n"
            "print(' '.join(third))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["handtune", "numpy"]


def test_ed25519_agrees_with_cryptography():
    rng = np.random.default_rng(3)
    for n in range(40):
        private = Ed25519PrivateKey.generate()
        public = private.public_key().public_bytes_raw()
        message = rng.bytes(int(rng.integers(0, 3000)))
        signature = private.sign(message)
        assert ed25519.verify(public, message, signature)
        flipped = bytearray(signature)
        flipped[n % 64] ^= 1 << (n % 8)
        assert not ed25519.verify(public, message, bytes(flipped))
        if message:
            changed = bytearray(message)
            changed[n % len(message)] ^= 0x20
            assert not ed25519.verify(public, bytes(changed), signature)
        other = Ed25519PrivateKey.generate().public_key().public_bytes_raw()
        assert not ed25519.verify(other, message, signature)
    # S >= L (a malleable signature) is refused
    private = Ed25519PrivateKey.generate()
    public = private.public_key().public_bytes_raw()
    sig = private.sign(b"x")
    s = int.from_bytes(sig[32:], "little") + ed25519._L
    assert not ed25519.verify(public, b"x", sig[:32] + s.to_bytes(32, "little"))


def test_runtime_loads_a_verified_unit(exported):
    path, key, ident, version, session = exported
    runtime = Runtime.load(path, key)
    assert runtime.info["decoder"] == ident and runtime.info["version"] == version
    assert runtime.info["approval"]["by"] == "dr-smith"
    assert runtime.info["approval"]["reason"] == REASON
    assert runtime.n_channels == session.n_channels and runtime.rate_hz == 30.0
    moved = max(np.max(np.abs(runtime.step(f))) for f in session.features[:600])
    assert moved > 0.2


def _refusals(data: bytes, keys: list[bytes], positions) -> list[int]:
    """Positions at which a changed byte was NOT refused."""
    passed = []
    for i in positions:
        changed = bytearray(data)
        changed[i] = (changed[i] + 1 + i % 200) % 256 or 1
        try:
            read_unit(bytes(changed), keys)
        except UnitError:
            continue
        passed.append(int(i))
    return passed


def test_any_changed_byte_is_refused(exported):
    path, key, *_ = exported
    data = path.read_bytes()
    keys = [ed25519.public_key_from_pem(key.read_bytes())]
    read_unit(data, keys)  # the file itself is fine
    rng = np.random.default_rng(11)
    # Spread over the file, and every byte of the numbers' exponents ("1e-05" -> "1E-05"
    # parses to the same value: the canonical check catches it) and the signature.
    positions = set(rng.choice(len(data), size=400, replace=False).tolist())
    positions |= {i for i in range(len(data)) if data[i:i + 1] == b"e"}
    start = data.index(b'"signature"')
    positions |= set(range(start, len(data)))
    assert not _refusals(data, keys, sorted(positions))
    upper = data.replace(b"e-05", b"E-05", 1)
    assert upper != data
    with pytest.raises(UnitError, match="canonical"):
        read_unit(upper, keys)


def test_unsigned_foreign_and_malformed_units_are_refused(exported, tmp_path):
    path, key, *_ = exported
    keys = [ed25519.public_key_from_pem(key.read_bytes())]
    document = json.loads(path.read_bytes())
    unsigned = canonical({"content": document["content"]}) + b"\n"
    with pytest.raises(UnitError, match="unsigned"):
        read_unit(unsigned, keys)
    # The same content signed by another key: refused, naming both ids.
    other = Ed25519PrivateKey.generate()
    other_id = ed25519.key_id(other.public_key().public_bytes_raw())
    forged = document_bytes(document["content"], {
        "algorithm": "ed25519", "key_id": other_id,
        "value": base64.b64encode(other.sign(signed_message(document["content"]))).decode()})
    with pytest.raises(UnitError, match=f"signed by key '{other_id}'"):
        read_unit(forged, keys)
    # ... also when it claims the trusted key's id.
    claimed = document_bytes(document["content"], {
        **json.loads(forged)["signature"], "key_id": document["signature"]["key_id"]})
    with pytest.raises(UnitError, match="signature does not match"):
        read_unit(claimed, keys)
    with pytest.raises(UnitError, match="not JSON"):
        read_unit(b"\x00garbage", keys)
    with pytest.raises(UnitError, match="no 'content'"):
        read_unit(b"[1, 2]", keys)
    (tmp_path / "bad.pem").write_text("hello")
    with pytest.raises(UnitError, match="bad.pem: no '-----BEGIN PUBLIC KEY-----'"):
        Runtime.load(path, tmp_path / "bad.pem")


def test_verify_prints_the_provenance_and_refuses_tampering(exported, tmp_path, capsys):
    path, key, ident, version, _ = exported
    assert main(["verify", str(path), "--key", str(key)]) == 0
    out = capsys.readouterr().out
    for text in ("signature verified", ident, f"version     {version}", "dr-smith", REASON,
                 "chain head  seal "):
        assert text in out
    data = bytearray(path.read_bytes())
    at = data.index(b'"threshold":{"neg":0.15') + len(b'"threshold":{"neg":0.1')
    data[at] = ord("6")  # one threshold 0.15 -> 0.16
    bad = tmp_path / "tampered.json"
    bad.write_bytes(bytes(data))
    assert main(["verify", str(bad), "--key", str(key)]) == 1
    assert "REFUSED" in capsys.readouterr().out and "signature does not match" in str(
        pytest.raises(UnitError, Runtime.load, bad, key).value)


def test_rotation_keeps_old_exports_verifiable(exported, tmp_path, capsys):
    path, key, *_ = exported
    ring = KeyRing(tmp_path / "keys")
    first = ring.ensure()
    second = ring.rotate()
    assert first != second
    listed = ring.public_keys()
    assert [k["key_id"] for k in listed] == [first, second]
    assert [k["current"] for k in listed] == [False, True]
    assert oct(os.stat(tmp_path / "keys" / f"{first}.key").st_mode & 0o777) == "0o600"
    every = ed25519.public_keys_from_pem(ring.pem(every=True))
    assert [ed25519.key_id(k) for k in every] == [first, second]
    # A file of several keys verifies an export by the key its signature names.
    both = tmp_path / "both.pem"
    both.write_text(ring.pem(every=True) + key.read_text())
    assert main(["verify", str(path), "--key", str(both)]) == 0
    only_new = tmp_path / "new.pem"
    only_new.write_text(ring.pem())
    assert main(["verify", str(path), "--key", str(only_new)]) == 1
    assert "not by the given key" in capsys.readouterr().out
