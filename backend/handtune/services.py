"""Application services: each use case of the dashboard once, called by the API's routes, the
job workers, the CLI and the demo (docs/design.md, "Architecture").

Framework-free: refusals are :class:`~handtune.errors.Refused` with the HTTP status that
says why. The numeric work is the library's (:mod:`handtune.evaluate`); what is stored is the
store's; this module joins them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from .decoder import Decoder
from .errors import Refused
from .params import ParamsError, ParamSet, defaults_for, from_arrays, params_from_dicts, with_arrays


class Store(Protocol):  # what the services use of handtune.store.Store
    def add_decoder(self, decoder: Decoder | None, info: dict[str, Any], **kw: Any) -> dict: ...

    def get_session(self, ident: str) -> dict[str, Any]: ...

    def get_job(self, ident: str) -> dict[str, Any]: ...

    def params(self, decoder_id: str, version: int | None = None) -> ParamSet: ...

    def update_params(self, decoder_id: str, change: Any, **kw: Any) -> tuple[ParamSet, list]: ...


# -- training -----------------------------------------------------------------------------------
def decoder_record(decoder: Decoder, *, seed: int | None, protocol: str,
                   test: np.ndarray | None, origin: str = "trained") -> dict[str, Any]:
    """The decoder's row: lag, selected channels by kind, split, timings."""
    kinds = [decoder.channel_kinds_[c] for c in decoder.channels_]
    timings = {k: round(float(v), 4) for k, v in decoder.timings_.items()}
    timings["total"] = round(sum(decoder.timings_.values()), 4)
    return {
        "channels": int(decoder.channels),
        "lag_samples": int(decoder.lag_),
        "lag_ms": round(1000.0 * decoder.lag_ / decoder.rate_hz_, 1),
        "rate_hz": float(decoder.rate_hz_),
        "dof_names": list(decoder.dof_names_),
        "n_inputs": len(decoder.baseline_),
        "selected": {kind: kinds.count(kind) for kind in ("neural", "emg")},
        "selected_channels": [int(c) for c in decoder.channels_],
        "split": {
            "train": [int(t) for t in decoder.train_trials_],
            "test": None if test is None else [int(t) for t in test],
        },
        "seed": seed,
        "protocol": protocol,
        "timings_s": timings,
        "origin": origin,
    }


def train(session: Any, *, channels: int, seed: int, protocol: str) -> dict[str, Any]:
    """Split the session's trials (seeded, per movement) and fit a decoder on the training
    half. Returns plain values a worker process can send back: ``{"document": decoder JSON,
    "info": its row, "params": version 1 (the MKF defaults) as DOF objects}``."""
    from .evaluate import fit_on_split

    decoder, _, test = fit_on_split(session, channels=channels, seed=seed)
    return {
        "document": decoder.to_json(),
        "info": decoder_record(decoder, seed=seed, protocol=protocol, test=test),
        "params": [d.to_dict() for d in defaults_for(decoder).dofs],
    }


def store_trained(store: Store, trained: Mapping[str, Any], *, session_id: str, actor: str,
                  source: str = "api", job_id: str | None = None) -> dict[str, Any]:
    """Store what :func:`train` returned, with its parameter version 1."""
    params = params_from_dicts(1, trained["params"], trained["info"]["dof_names"])
    return store.add_decoder(None, trained["info"], session_id=session_id, params=params,
                             actor=actor, source=source, job_id=job_id,
                             document=trained["document"])


# -- parameters from the optimiser --------------------------------------------------------------
def apply_parameters(store: Store, decoder_id: str, thresholds: Any, gains: Any, *,
                     actor: str, reason: str) -> ParamSet:
    """A new parameter version with these (D, 2) thresholds and gains (modes and switches
    kept), audited as the optimiser's."""
    new, _ = store.update_params(
        decoder_id, lambda current: with_arrays(current, thresholds, gains),
        actor=actor, source="optimiser", reason=reason)
    return new


def job_parameters(store: Store, decoder_id: str, job_id: str,
                   point: int | None) -> tuple[list, list, str]:
    """The thresholds and gains of a finished optimisation job, or of point ``point`` of a
    frontier job, with a label for the audit's reason."""
    job = store.get_job(job_id)
    if job["subject"] != decoder_id or job["kind"] not in ("optimize", "frontier"):
        raise Refused(409, f"job {job_id!r} is not an optimisation or frontier job of decoder "
                           f"{decoder_id!r}")
    if job["state"] != "done":
        raise Refused(409, f"job {job_id!r} is {job['state']}, not done")
    result = job["result"]
    if job["kind"] == "frontier":
        points = result["points"]
        if point is None or point >= len(points):
            raise Refused(422, f"point: expected an index in [0, {len(points)}) of job "
                               f"{job_id!r}'s frontier")
        chosen = points[point]
        label = (f"frontier job {job_id} point {point} (intended weight "
                 f"{chosen['intended_weight']})")
    else:
        if point is not None:
            raise Refused(422, f"point: job {job_id!r} is an optimisation, not a frontier; "
                               "leave point out")
        chosen = result
        label = f"optimize job {job_id} ({result['mode']}, {result['protocol']})"
    return chosen["thresholds"], chosen["gains"], label


# -- decoder import ----------------------------------------------------------------------------
def parse_decoder_document(data: Any) -> tuple[Decoder, ParamSet]:
    """A portable decoder document (``GET /api/decoders/{id}/export``) checked field by
    field: the decoder and its parameters (``params`` when given, else its thresholds and
    gains). 422 names the field."""
    try:
        decoder = Decoder.from_dict(data)
    except ValueError as exc:
        raise Refused(422, str(exc)) from None
    names = tuple(decoder.dof_names_)
    try:
        given = data.get("params")
        if isinstance(given, dict) and "dofs" in given:
            params = params_from_dicts(1, given["dofs"], names)
        else:
            params = from_arrays(1, names, decoder.thresholds_, decoder.gains_)
    except ParamsError as exc:
        raise Refused(422, f"decoder: params: {exc}") from None
    return decoder, params


def import_decoder(store: Store, data: Any, *, actor: str, source: str) -> dict[str, Any]:
    """Store an imported decoder document. It is linked to its session when that session is in
    this store and fits (channels, DOFs, trials and fingerprint); otherwise it stands alone."""
    decoder, params = parse_decoder_document(data)
    session_id = data.get("session") if isinstance(data.get("session"), str) else None
    test = None
    if session_id is not None:
        try:
            session = store.get_session(session_id)
        except LookupError:
            session_id = None
        else:
            own = decoder.session_fingerprint_
            if (session["n_channels"] != len(decoder.baseline_)
                    or tuple(session["dof_names"]) != tuple(decoder.dof_names_)
                    or decoder.train_trials_.max() >= session["n_trials"]
                    or (own is not None and session.get("fingerprint") not in (None, own))):
                session_id = None
            else:
                test = np.setdiff1d(np.arange(session["n_trials"]), decoder.train_trials_)
    info = decoder_record(decoder, seed=None, protocol="paper", test=test, origin="imported")
    return store.add_decoder(decoder, info, session_id=session_id, params=params,
                             actor=actor, source=source)


# -- session traces -----------------------------------------------------------------------------
def session_traces(arrays: Mapping[str, Any], *, start: int, stop: int | None,
                   max_points: int, channels: Sequence[int]) -> dict[str, Any]:
    """Downsampled cue (every DOF) and features of a session's arrays (memory-mapped: only the
    rows shown are read) for plots: every ``step``-th sample of [start, stop),
    ``step = ceil((stop - start) / max_points)``. Features are the mean over the channels of
    each kind plus the given ``channels`` (keyed by name, else ``"channel <i>"``)."""
    features, kinematics = arrays["features"], arrays["kinematics"]
    n = features.shape[0]
    stop = n if stop is None else min(stop, n)
    if start >= stop:
        raise Refused(422, f"query start: {start} must be below stop {stop} (the session has "
                           f"{n} samples)")
    step = max(1, math.ceil((stop - start) / max_points))
    index = np.arange(start, stop, step)
    rows = np.asarray(features[index], dtype=np.float64)  # (P, C): only these rows are read
    cue = np.asarray(kinematics[index], dtype=np.float64)
    kinds = np.asarray(arrays["channel_kinds"])
    out_features: dict[str, list[float]] = {}
    for kind in ("neural", "emg"):
        mask = kinds == kind
        if mask.any():
            out_features[f"{kind} (mean)"] = np.round(rows[:, mask].mean(axis=1), 4).tolist()
    names = arrays["channel_names"]
    for c in channels:
        label = names[c] if names is not None else f"channel {c}"
        out_features[label] = np.round(rows[:, c], 4).tolist()
    bounds = arrays["trial_bounds"]
    inside = bounds[(bounds[:, 1] > start) & (bounds[:, 0] < stop)]
    rate = float(arrays["rate_hz"])
    return {
        "start": start, "stop": stop, "step": step, "rate_hz": rate,
        "t_s": np.round(index / rate, 4).tolist(),
        "cue": {name: np.round(cue[:, d], 4).tolist()
                for d, name in enumerate(arrays["dof_names"])},
        "features": out_features,
        "trials": inside.tolist(),
    }
