"""Shared helpers of the runtime and signed-export tests: a store with a decoder and a tuned
parameter version (every mode and output stage in use), exported to a unit file."""

from __future__ import annotations

import numpy as np

from handtune.decoder import Decoder
from handtune.params import params_from_dicts
from handtune.simulate import simulate_session
from handtune.store import Store
from handtune.unit_export import export_unit, key_ring
from store_support import add_session

REASON = "tuned in clinic for home use"


def tuned_dofs(current) -> list[dict]:
    """The current set with thresholds and gains moved and, on the first five DOFs, velocity,
    leaky and latching control, the latch, competition, the movement gate, a lock and a
    link."""
    dofs = [d.to_dict() for d in current.dofs]
    names = [d["name"] for d in dofs]
    for i, d in enumerate(dofs):
        d["threshold"] = {"pos": 0.1 + 0.02 * i, "neg": 0.15}
        d["gain"] = {"pos": 1.4, "neg": 1.2 + 0.1 * i}
        d["enabled"] = True
    dofs[0]["mode"] = "velocity"
    dofs[1]["mode"], dofs[1]["leak"] = "leaky", 2.0
    dofs[2]["mode"], dofs[2]["latch"] = "latching", 40.0
    dofs[3]["competition"], dofs[3]["latch"] = 0.5, 200.0
    dofs[0]["gate"], dofs[3]["gate"] = 0.1, 0.15
    if len(dofs) > 5:
        dofs[4]["lock"] = 0.25
        dofs[5]["link"] = names[3]
    return dofs


def make_store(tmp_path):
    """(store, decoder id, tuned version, session) on a simulated participant."""
    session = simulate_session("amputee-emg", seed=1, trials=2, hold_s=1.0)
    decoder = Decoder(channels=16).fit(session, np.arange(0, session.n_trials, 2))
    store = Store(tmp_path / "data")
    srow = add_session(store, session, tmp_path)
    drow = store.add_decoder(decoder, {}, session_id=srow["id"])
    ident = drow["id"]
    params, _ = store.update_params(
        ident, lambda cur: params_from_dicts(cur.version, tuned_dofs(cur), cur.names),
        actor="dr-smith", source="api", reason=REASON, user="dr-smith")
    return store, ident, params.version, session


def export_to(store, ident, version, path):
    """Export to ``path``; the public key's PEM path beside it."""
    path.write_bytes(export_unit(store, ident, version, actor="dr-smith", source="api",
                                 user="dr-smith"))
    key = path.with_suffix(".pem")
    key.write_text(key_ring(store).pem())
    return path, key
