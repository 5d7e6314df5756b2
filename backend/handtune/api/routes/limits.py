"""``GET /api/limits``: every bound the server enforces on what the page offers, so the page
never allows what the server refuses (parameter bounds, trials per movement, channels to keep,
task fields). Read from the parameter model and the request models themselves."""

from __future__ import annotations

import typing
from typing import Any

import annotated_types
from fastapi import APIRouter
from pydantic import BaseModel

from ... import params
from ..schemas import (
    FrontierRequest,
    OptimizeRequest,
    SessionPatch,
    SimulateRequest,
    TrainRequest,
)
from .live import StartRequest, TaskRequest
from .recordings import RecordRequest

router = APIRouter(tags=["limits"])

_BOUNDS = {annotated_types.Ge: ("min", False), annotated_types.Gt: ("min", True),
           annotated_types.Le: ("max", False), annotated_types.Lt: ("max", True)}
_ATTR = {annotated_types.Ge: "ge", annotated_types.Gt: "gt",
         annotated_types.Le: "le", annotated_types.Lt: "lt"}


def field_limits(model: type[BaseModel]) -> dict[str, dict[str, Any]]:
    """The numeric fields of a request model: ``{name: {"type", "min", "max",
    "min_exclusive", "max_exclusive", "default"}}`` (a bound absent when there is none)."""
    out: dict[str, dict[str, Any]] = {}
    for name, field in model.model_fields.items():
        kind = field.annotation
        given = typing.get_args(kind)
        if type(None) in given and len(given) == 2:  # optional, e.g. max_intended_increase
            kind = next(a for a in given if a is not type(None))
        if kind not in (int, float):
            continue
        entry: dict[str, Any] = {"type": "integer" if kind is int else "number"}
        for constraint in field.metadata:
            bound = _BOUNDS.get(type(constraint))
            if bound is not None:
                key, exclusive = bound
                entry[key] = getattr(constraint, _ATTR[type(constraint)])
                entry[f"{key}_exclusive"] = exclusive
        if not field.is_required() and field.default is not None:
            entry["default"] = field.default
        out[name] = entry
    return out


def text_limits(model: type[BaseModel]) -> dict[str, dict[str, Any]]:
    """The text fields of a request model: ``{name: {"type": "text", "max_length"}}``."""
    out: dict[str, dict[str, Any]] = {}
    for name, field in model.model_fields.items():
        for constraint in field.metadata:
            if isinstance(constraint, annotated_types.MaxLen) and name != "reason":
                out[name] = {"type": "text", "max_length": constraint.max_length}
    return out


def list_limits(model: type[BaseModel], name: str) -> dict[str, Any]:
    """A list field of numbers: its length bounds and every item's bounds (``"items"``)."""
    field = model.model_fields[name]
    entry: dict[str, Any] = {"type": "list"}
    for constraint in field.metadata:
        if isinstance(constraint, annotated_types.MinLen):
            entry["min_length"] = constraint.min_length
        if isinstance(constraint, annotated_types.MaxLen):
            entry["max_length"] = constraint.max_length
    item = typing.get_args(field.annotation)[0]
    item_entry: dict[str, Any] = {"type": "number"}
    for constraint in getattr(item, "__metadata__", ()):
        for part in getattr(constraint, "metadata", [constraint]):
            bound = _BOUNDS.get(type(part))
            if bound is not None:
                key, exclusive = bound
                item_entry[key] = getattr(part, _ATTR[type(part)])
                item_entry[f"{key}_exclusive"] = exclusive
    entry["items"] = item_entry
    return entry


class LimitsOut(BaseModel):
    params: dict[str, Any]
    simulate: dict[str, Any]
    train: dict[str, Any]
    optimize: dict[str, Any]
    frontier: dict[str, Any]
    live: dict[str, Any]
    task: dict[str, Any]
    session: dict[str, Any] = {}
    record: dict[str, Any] = {}


@router.get("/api/limits", response_model=LimitsOut)
def get_limits() -> dict[str, Any]:
    """Per form, its numeric fields' bounds (``min``/``max``, each maybe exclusive) and
    defaults; ``params`` has the threshold and gain bounds and the control modes."""
    return {
        "params": params.limits(),
        "simulate": field_limits(SimulateRequest),
        "train": field_limits(TrainRequest),
        "optimize": field_limits(OptimizeRequest),
        "frontier": {**field_limits(FrontierRequest),
                     "weights": list_limits(FrontierRequest, "weights")},
        "live": field_limits(StartRequest),
        "task": field_limits(TaskRequest),
        "session": text_limits(SessionPatch),
        "record": field_limits(RecordRequest),  # the training session's phases as defaults
    }
