"""Offline tuning of a decoder: optimisation and frontier jobs, and its evaluation."""

from __future__ import annotations

import collections
import threading
from typing import Annotated, Any, Literal

import anyio
import numpy as np
from fastapi import APIRouter, Query, Request
from fastapi.responses import JSONResponse

from ... import services
from ...decoder import default_parameters
from ...decoder import stages as registry
from ...decoder.step import provided_inputs
from ...params import with_arrays
from ...store import Store
from .. import work
from ..deps import ActorDep, JobsDep, StoreDep
from ..errors import ApiError
from ..schemas import FrontierRequest, Job, OptimizeRequest

router = APIRouter(tags=["evaluation"])

EVALUATION_CACHE = 8


def _inputs(store: Store, decoder_id: str) -> tuple[dict, str, str]:
    info = store.get_decoder(decoder_id)
    if info["session"] is None:
        raise ApiError(409, f"decoder {decoder_id!r} has no session in this store (imported); "
                            "evaluation and optimisation need the session it was trained on")
    return info, str(store.session_path(info["session"])), str(store.decoder_path(decoder_id))


def _check_stage_inputs(store: Store, decoder_id: str, mode: str, stages: list[str]) -> None:
    """422 before a job for a stage the decoder has nothing to run on (the gate of a decoder
    file older than its classifier)."""
    tuned = ["gate"] * (mode == "gate") + list(stages)
    lacking = registry.lacking_input(tuned, provided_inputs(store.decoder_model(decoder_id)))
    if lacking is not None:
        field = "mode" if mode == "gate" and lacking[0].name == "gate" else "stages"
        raise ApiError(422, f"{field}: {registry.no_input(*lacking)}")


@router.post("/api/decoders/{decoder_id}/optimize", status_code=202, response_model=Job)
def optimize(decoder_id: str, body: OptimizeRequest, store: StoreDep, jobs: JobsDep,
             actor: ActorDep) -> JSONResponse:
    """Optimise thresholds and gains (a job). The result holds ``thresholds``, ``gains``,
    ``dofs`` (the parameter set it would make), ``before`` and ``after`` metrics; with
    ``apply`` it becomes a new parameter version at once (audit source ``optimiser``),
    otherwise apply it with ``POST .../params/apply {"job": id}``."""
    info, session_path, decoder_path = _inputs(store, decoder_id)
    protocol = body.protocol or info.get("protocol") or "paper"
    if body.mode is None:
        from ...evaluate.optimize import recommended_mode  # scipy: not at the server's start

        mode = recommended_mode(store.decoder_model(decoder_id))
    else:
        mode = body.mode
    if body.stages and mode == "uniform":
        raise ApiError(422, "stages: output stages are tuned per DOF; use mode per_dof or gate")
    _check_stage_inputs(store, decoder_id, mode, body.stages)
    current = store.params(decoder_id)
    thresholds, gains, _, _ = current.arrays()
    # The version it starts from: applying never overwrites a change made after it.
    request = {**body.model_dump(), "mode": mode, "protocol": protocol,
               "params_version": current.version}
    job = store.create_job("optimize", decoder_id, request)
    seed = info.get("seed") or 0

    def on_done(value: dict[str, Any]) -> None:
        proposed = with_arrays(store.params(decoder_id), value["thresholds"], value["gains"],
                               value.get("stages"))
        value["dofs"] = [d.to_dict() for d in proposed.dofs]
        value["applied_version"] = None
        value["params_version"] = current.version
        if body.apply:
            label = f"optimize job {job['id']} ({mode}, {protocol})"
            try:
                value["applied_version"] = services.apply_parameters(
                    store, decoder_id, value["thresholds"], value["gains"], actor=actor.name,
                    reason=body.reason or f"apply {label}", user=actor.user, note=actor.note,
                    stages=value.get("stages"), based_on=current.version, what=label,
                ).version
            except services.ApplyConflict as exc:  # done, not applied: the result stays
                value["conflict"] = exc.to_dict()
        store.finish_job(job["id"], value)

    jobs.submit(job["id"], work.optimize, session_path, decoder_path, mode, protocol,
                int(seed), body.intended_weight, body.unintended_weight, thresholds.tolist(),
                gains.tolist(), body.objective, list(body.stages), body.max_intended_increase,
                current.tuned_stages(), body.criterion, body.nested_tuning, on_done=on_done)
    return JSONResponse(job, status_code=202)


@router.post("/api/decoders/{decoder_id}/frontier", status_code=202, response_model=Job)
def frontier(decoder_id: str, body: FrontierRequest, store: StoreDep,
             jobs: JobsDep) -> JSONResponse:
    """The intended / unintended trade-off (a job): per-DOF optimisation for each intended
    weight. Result: ``{"kf", "mkf", "points": [{"intended_weight", "intended_rmse",
    "unintended_rmse", "hold_s", "thresholds", "gains", "dominated", "beats_kf"}...]}``;
    with ``compare_stages`` also ``"stages_points"``, the same weights tuned with those
    output stages (issue 25). Apply a point with ``POST .../params/apply {"job": id,
    "point": i}``."""
    _, session_path, decoder_path = _inputs(store, decoder_id)
    job = store.create_job("frontier", decoder_id, {
        **body.model_dump(), "params_version": store.params(decoder_id).version})
    jobs.submit(job["id"], work.frontier, session_path, decoder_path, list(body.weights),
                body.unintended_weight, body.objective, list(body.stages),
                list(body.compare_stages))
    return JSONResponse(job, status_code=202)


class _Cache:
    """The last few evaluations, keyed by decoder, parameters and size."""

    def __init__(self, size: int):
        self.size, self.items = size, collections.OrderedDict()
        self.lock = threading.Lock()

    def get(self, key: Any) -> Any:
        with self.lock:
            if key in self.items:
                self.items.move_to_end(key)
                return self.items[key]
        return None

    def put(self, key: Any, value: Any) -> None:
        with self.lock:
            self.items[key] = value
            while len(self.items) > self.size:
                self.items.popitem(last=False)


def _cache(request: Request) -> _Cache:
    state = request.app.state
    if not hasattr(state, "evaluation_cache"):
        state.evaluation_cache = _Cache(EVALUATION_CACHE)
    return state.evaluation_cache


def _evaluation_inputs(store: Store, decoder_id: str, params: str
                       ) -> tuple[str, str, np.ndarray, np.ndarray, int | None, dict | None]:
    """The files, the parameters to score and their output stages (store reads and a
    decoder load: in a thread, not on the event loop)."""
    _, session_path, decoder_path = _inputs(store, decoder_id)
    version = None
    stages = None
    if params == "current":
        current = store.params(decoder_id)
        thresholds, gains, _, _ = current.arrays()
        version = current.version
        stages = current.tuned_stages()
    elif params == "default":
        thresholds, gains = default_parameters(store.decoder_model(decoder_id).cued_)
    else:
        done = store.list_jobs(subject=decoder_id, kind="optimize", state="done", limit=1)
        if not done:
            raise ApiError(409, f"decoder {decoder_id!r} has no finished optimisation; run "
                                f"POST /api/decoders/{decoder_id}/optimize first")
        thresholds = np.asarray(done[0]["result"]["thresholds"], dtype=float)
        gains = np.asarray(done[0]["result"]["gains"], dtype=float)
        stages = done[0]["result"].get("stages")
    return session_path, decoder_path, thresholds, gains, version, stages


@router.get("/api/decoders/{decoder_id}/evaluation")
async def evaluation(
    decoder_id: str,
    request: Request,
    store: StoreDep,
    jobs: JobsDep,
    params: Annotated[Literal["current", "default", "optimal"], Query(
        description="which parameters to score as 'current'")] = "current",
    max_points: Annotated[int, Query(ge=10, le=20000)] = 1000,
    objective: Annotated[Literal["pooled", "per-dof"] | None, Query(
        description="report each filter's objective of this kind")] = None,
    max_intended_increase: Annotated[float | None, Query(
        ge=0.0, le=10.0, allow_inf_nan=False,
        description="report whether the chosen parameters' intended RMSE is within "
                    "(1 + X) x the KF's on these trials")] = None,
) -> JSONResponse:
    """KF, MKF and the chosen parameters' metrics on the decoder's test trials, with
    downsampled output-vs-cue traces per DOF (``handtune.evaluate.evaluate_decoder``), the
    chosen parameters with their output stages. ``optimal`` is the latest finished
    optimisation job's result (409 when there is none). With ``objective``, ``"objective"``
    has each filter's objective value; with ``max_intended_increase``, ``"constraint"`` says
    whether the chosen parameters meet it on these trials."""
    (session_path, decoder_path, thresholds, gains, version,
     stages) = await anyio.to_thread.run_sync(_evaluation_inputs, store, decoder_id, params)
    key = (decoder_id, thresholds.tobytes(), gains.tobytes(), max_points, repr(stages),
           objective, max_intended_increase)
    cache = _cache(request)
    result = cache.get(key)
    if result is None:
        try:
            result = await jobs.call(work.evaluate, session_path, decoder_path,
                                     thresholds.tolist(), gains.tolist(), max_points, stages,
                                     objective, max_intended_increase)
        except ValueError as exc:
            raise ApiError(409, f"decoder {decoder_id!r}: cannot evaluate: {exc}") from None
        cache.put(key, result)
    return JSONResponse({**result, "params": params, "version": version})
