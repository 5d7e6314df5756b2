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
from .decoder import stages as registry
from .decoder.step import provided_inputs
from .errors import Refused
from .params import (
    ParamsError,
    ParamSet,
    defaults_for,
    diff,
    from_arrays,
    params_from_dicts,
    require_inputs,
    with_arrays,
)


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


def train(session: Any, *, channels: int, seed: int, protocol: str,
          parameters: Sequence[Mapping[str, Any]] | None = None,
          parameters_from: str | None = None) -> dict[str, Any]:
    """Split the session's trials (seeded, per movement) and fit a decoder on the training
    half, skipping the feature columns the session's ``meta["excluded_columns"]`` names (the
    channels switched off in the signal check). Returns plain values a worker process can
    send back: ``{"document": decoder JSON, "info": its row, "params": version 1 as DOF
    objects}``: the MKF defaults, or (recalibration) ``parameters``, the DOF objects of
    decoder ``parameters_from``'s current version, whose thresholds, gains, modes and stages
    carry over DOF by DOF (a DOF they lack gets the defaults)."""
    from .evaluate import fit_on_split

    excluded = session.meta.get("excluded_columns") if isinstance(session.meta, dict) else None
    exclude = [int(c) for c in excluded] if isinstance(excluded, list) else []
    decoder, _, test = fit_on_split(session, channels=channels, seed=seed, exclude=exclude)
    info = decoder_record(decoder, seed=seed, protocol=protocol, test=test)
    dofs = [d.to_dict() for d in defaults_for(decoder).dofs]
    if parameters is not None:
        dofs = carried_parameters(dofs, parameters)
        info["parameters_from"] = parameters_from
    if exclude:
        info["excluded_channels"] = exclude
    return {"document": decoder.to_json(), "info": info, "params": dofs}


def carried_parameters(defaults: Sequence[Mapping[str, Any]],
                       old: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Recalibration: the new decoder's DOF objects with every DOF the old decoder also has
    taken from it (a link to a DOF the new decoder lacks is dropped)."""
    names = {d["name"] for d in defaults}
    by_name = {d["name"]: dict(d) for d in old if d.get("name") in names}
    out = []
    for d in defaults:
        carried = by_name.get(d["name"])
        for stage in registry.stages():  # a stage naming a DOF the new decoder lacks: off
            if (carried is not None and stage.kind == "dof"
                    and carried.get(stage.name) not in (None, *names)):
                carried[stage.name] = None
        out.append(carried if carried is not None else dict(d))
    return out


def store_trained(store: Store, trained: Mapping[str, Any], *, session_id: str, actor: str,
                  source: str = "api", job_id: str | None = None) -> dict[str, Any]:
    """Store what :func:`train` returned, with its parameter version 1."""
    params = params_from_dicts(1, trained["params"], trained["info"]["dof_names"])
    origin = trained["info"].get("parameters_from")
    extra = {} if origin is None else {"reason": f"parameters from decoder {origin}"}
    return store.add_decoder(None, trained["info"], session_id=session_id, params=params,
                             actor=actor, source=source, job_id=job_id,
                             document=trained["document"], **extra)


# -- parameters from the optimiser --------------------------------------------------------------
class ApplyConflict(Refused):
    """409: applying an optimiser's result would overwrite changes made after it started."""

    def __init__(self, decoder_id: str, what: str, based_on: int, current: int,
                 paths: list[str]):
        shown = ", ".join(paths[:6]) + (f" and {len(paths) - 6} more" if len(paths) > 6 else "")
        later = (f"version {current}" if current == based_on + 1
                 else f"versions {based_on + 1} to {current}")
        super().__init__(409, (
            f"params of decoder {decoder_id!r}: {what} started from parameter version "
            f"{based_on}; {later} changed {shown} since, which applying it would overwrite. "
            f"Nothing was applied: optimise again from version {current}, or apply with "
            f"If-Match: {current} to overwrite those changes"))
        self.decoder_id, self.based_on, self.current, self.paths = (
            decoder_id, based_on, current, paths)

    def to_dict(self) -> dict[str, Any]:
        """What a job's result shows of the conflict."""
        return {"status": self.status, "detail": str(self), "based_on_version": self.based_on,
                "current_version": self.current, "paths": self.paths}


def apply_parameters(store: Store, decoder_id: str, thresholds: Any, gains: Any, *,
                     actor: str, reason: str, user: str | None = None,
                     note: str | None = None,
                     stages: Mapping[str, Any] | None = None,
                     based_on: int | None = None, expected_version: int | None = None,
                     what: str = "the optimisation") -> ParamSet:
    """A new parameter version with these (D, 2) thresholds and gains (modes, switches and
    output stages kept, except the tuned ``stages``: ``{name: [value per DOF]}``), audited
    as the optimiser's, in the name of the account ``user`` who applied it.

    ``based_on``: the version ``what`` (the optimisation) started from. A change made since
    to a value the apply writes is never overwritten: :class:`ApplyConflict` (409) names the
    versions and the values, and nothing is applied; changes to other values (a mode, a
    switch) stay as they are. ``expected_version`` (an ``If-Match``) must be the current
    version (else :class:`~handtune.store.StaleVersion`, 412); a caller that sends it has
    seen that version, so the apply goes on top of it.
    """
    base = None
    if based_on is not None and expected_version is None:
        base = store.params(decoder_id, based_on)

    def change(current: ParamSet) -> ParamSet:
        proposed = with_arrays(current, thresholds, gains, stages)
        if base is not None and current.version != base.version:
            # In the write transaction: what changed since the start and would be rewritten.
            since = {path for path, _, _ in diff(base, current)}
            written = [path for path, _, _ in diff(current, proposed) if path in since]
            if written:
                raise ApplyConflict(decoder_id, what, base.version, current.version, written)
        return proposed

    new, _ = store.update_params(
        decoder_id, change, expected_version=expected_version,
        actor=actor, source="optimiser", reason=reason, user=user, note=note)
    return new


def job_base_version(store: Store, job_id: str) -> int | None:
    """The parameter version an optimisation or frontier job started from (``params_version``
    of its request), None for a job from before handtune recorded it."""
    version = store.get_job(job_id)["request"].get("params_version")
    return version if isinstance(version, int) and not isinstance(version, bool) else None


def frontier_points(result: Mapping[str, Any]) -> list[dict[str, Any]]:
    """A frontier job's points as ``point`` indexes them: today's curve, then the stages'
    curve (``stages_points``, when the job compared it)."""
    return [*result["points"], *(result.get("stages_points") or [])]


def job_stages(store: Store, job_id: str, point: int | None) -> dict[str, Any] | None:
    """The output stages a finished optimisation (or frontier point) tuned, or None (a job
    :func:`job_parameters` has checked)."""
    result = store.get_job(job_id)["result"]
    chosen = frontier_points(result)[point] if point is not None and "points" in result \
        else result
    stages = chosen.get("stages")
    return stages if isinstance(stages, dict) else None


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
        points = frontier_points(result)
        if point is None or point >= len(points):
            raise Refused(422, f"point: expected an index in [0, {len(points)}) of job "
                               f"{job_id!r}'s frontier (its points, then its stages_points)")
        chosen = points[point]
        curve = " with stages" if point >= len(result["points"]) else ""
        label = (f"frontier job {job_id} point {point}{curve} (intended weight "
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
        require_inputs(params, provided_inputs(decoder))  # e.g. a gate without its classifier
    except ParamsError as exc:
        raise Refused(422, f"decoder: params: {exc}") from None
    return decoder, params


def import_decoder(store: Store, data: Any, *, actor: str, source: str,
                   user: str | None = None, note: str | None = None,
                   reason: str | None = None) -> dict[str, Any]:
    """Store an imported decoder document. It is linked to its session when that session is in
    this store and fits (channels, DOFs, trials and fingerprint); otherwise it stands alone.
    Its parameters become version 1 with ``reason``, and the import is an audit event
    (``decoder.import``) naming the account ``user`` (docs/security.md)."""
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
    origin = data.get("exported_from") if isinstance(data.get("exported_from"), str) else None
    reason = reason or (f"imported from decoder {origin}" if origin else "imported")
    event = {"path": "decoder.import", "actor": actor, "user": user, "source": source,
             "note": note, "reason": reason,
             "new": {"exported_from": origin, "session": session_id,
                     "params": [d.to_dict() for d in params.dofs]}}
    return store.add_decoder(decoder, info, session_id=session_id, params=params,
                             actor=actor, source=source, reason=reason, event=event)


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


# -- recordings: append, compare ------------------------------------------------------------------
def append_sessions(base: Any, added: Any, *, meta: Mapping[str, Any] | None = None) -> Any:
    """A new session: ``base``'s samples and trials, then ``added``'s (its trial bounds moved
    by base's length); neither changes. The channels (kinds and names), DOFs and rate must
    be the same. ``meta``: base's, with ``appended`` ({``base``, ``added``: their
    fingerprints, ``at``: the sample where added's begin}) and added's recording details
    under ``added_meta``, unless given."""
    from .session import Session

    for key in ("channel_kinds", "dof_names"):
        if tuple(getattr(base, key)) != tuple(getattr(added, key)):
            raise Refused(422, f"append: {key} differ ({len(getattr(base, key))} and "
                               f"{len(getattr(added, key))}); a session is appended only to "
                               "one with the same channels and DOFs")
    if base.channel_names is not None and added.channel_names is not None and \
            tuple(base.channel_names) != tuple(added.channel_names):
        raise Refused(422, "append: channel_names differ")
    if base.rate_hz != added.rate_hz:
        raise Refused(422, f"append: rates differ ({base.rate_hz} and {added.rate_hz} Hz)")
    at = base.n_samples
    if meta is None:
        meta = {**base.meta,
                "appended": {"base": base.fingerprint(), "added": added.fingerprint(),
                             "at": at, "base_trials": base.n_trials,
                             "added_trials": added.n_trials},
                "added_meta": dict(added.meta)}
    return Session(
        features=np.concatenate([base.features, added.features]),
        kinematics=np.concatenate([base.kinematics, added.kinematics]),
        rate_hz=base.rate_hz,
        trial_bounds=np.concatenate([base.trial_bounds, added.trial_bounds + at]),
        channel_kinds=tuple(base.channel_kinds),
        dof_names=tuple(base.dof_names),
        channel_names=base.channel_names or added.channel_names,
        trial_movements=tuple(base.movements()) + tuple(added.movements()),
        meta=dict(meta),
    )


def compare_decoders(session: Any, decoders: Sequence[tuple[str, Any, Any, Any]], *,
                     seed: int = 0) -> dict[str, Any]:
    """Old and new decoders side by side on one session's test trials (recalibration): the
    test trials of the first decoder trained on this session (its fingerprint), else the
    session's seeded per-movement test half. ``decoders``: ``(id, decoder, thresholds,
    gains)``; each gets its KF, MKF and current-parameter metrics on those trials."""
    from .evaluate import evaluate_decoder, split_trials

    trials = None
    for _, decoder, _, _ in decoders:
        if getattr(decoder, "session_fingerprint_", None) == session.fingerprint():
            trials = np.setdiff1d(np.arange(session.n_trials), decoder.train_trials_)
            break
    if trials is None or not len(trials):
        trials = split_trials(session, seed)[1]
    out = []
    for ident, decoder, thresholds, gains in decoders:
        if len(decoder.baseline_) != session.n_channels:
            raise Refused(422, f"decoders: {ident} takes {len(decoder.baseline_)} channels, "
                               f"the session has {session.n_channels}")
        if tuple(decoder.dof_names_) != tuple(session.dof_names):
            raise Refused(422, f"decoders: {ident}'s DOFs are not the session's")
        scores = evaluate_decoder(decoder, session, trials, np.asarray(thresholds, float),
                                  np.asarray(gains, float), traces=False)
        out.append({"id": ident, "trained_here":
                    getattr(decoder, "session_fingerprint_", None) == session.fingerprint(),
                    **{k: scores[k] for k in ("kf", "mkf", "current")}})
    return {"trials": [int(t) for t in trials], "decoders": out}
