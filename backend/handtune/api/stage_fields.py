"""The output stages' fields of the request and response bodies, from the stage registry
(:mod:`handtune.decoder.stages`): each stage's field is validated with its limits, and shown
in the OpenAPI schema with them, at the time of the request or of the schema, so that a stage
registered at any time is a field of the DOF bodies (one module adds a stage)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Any, ClassVar

from pydantic import AfterValidator, BaseModel, Field, TypeAdapter, ValidationError, model_validator
from pydantic_core import InitErrorDetails, PydanticCustomError

from ..decoder import stages as registry

_ADAPTERS: dict[tuple[registry.Stage, bool], TypeAdapter[Any]] = {}


def _annotation(stage: registry.Stage, patch: bool) -> Any:
    """The field's type: a number within the stage's limits (a DOF name of at most 64
    characters), None allowed where the stage is nullable or in a patch."""
    if stage.kind == "dof":
        base: Any = Annotated[str, Field(max_length=64)]
    else:
        bounds = {("gt" if stage.min_exclusive else "ge"): stage.minimum,
                  ("lt" if stage.max_exclusive else "le"): stage.maximum}
        base = Annotated[float, Field(allow_inf_nan=False,
                                      **{k: v for k, v in bounds.items() if v is not None})]
    return base | None if stage.nullable or patch else base


def adapter(stage: registry.Stage, patch: bool) -> TypeAdapter[Any]:
    key = (stage, patch)
    if key not in _ADAPTERS:
        _ADAPTERS[key] = TypeAdapter(_annotation(stage, patch))
    return _ADAPTERS[key]


class StageFields(BaseModel):
    """A body with one field per registered stage (``extra="allow"`` in the model's config:
    an unknown field is still refused, as ``extra="forbid"`` does)."""

    stage_patch: ClassVar[bool] = False  # a patch: every stage field optional, no defaults

    @model_validator(mode="wrap")
    @classmethod
    def _stage_fields(cls, data: Any, handler: Callable[[Any], Any]) -> Any:
        if not isinstance(data, dict):
            return handler(data)
        patch = cls.stage_patch
        errors: list[InitErrorDetails] = []
        clean: dict[str, Any] = {}
        for key, value in data.items():
            if key in cls.model_fields:
                clean[key] = value
                continue
            if key not in registry.names():
                errors.append(InitErrorDetails(type="extra_forbidden", loc=(key,), input=value))
                continue
            try:
                clean[key] = adapter(registry.get(key), patch).validate_python(value, strict=True)
            except ValidationError as exc:
                for err in exc.errors():
                    errors.append(InitErrorDetails(
                        type=PydanticCustomError(err["type"], err["msg"]),
                        loc=(key, *err["loc"]), input=value))
        if errors:
            raise ValidationError.from_exception_data(cls.__name__, errors)
        return handler(clean)

    def stage_changes(self) -> dict[str, Any]:
        """The stage fields given (a patch): null given switches a nullable stage off, and
        leaves another as it is."""
        out = {}
        for key, value in (self.__pydantic_extra__ or {}).items():
            if value is not None or registry.get(key).nullable:
                out[key] = value
        return out

    @staticmethod
    def schema_of_stages(patch: bool) -> Callable[[dict[str, Any]], None]:
        """The model's ``json_schema_extra``: a property per registered stage, with its
        limits, description and default (none in a patch); no other extra property."""
        def extend(schema: dict[str, Any]) -> None:
            properties = schema.setdefault("properties", {})
            for stage in registry.stages():
                field = {**adapter(stage, patch).json_schema(), "title": stage.name.title(),
                         "description": stage.description}
                if not patch:
                    field["default"] = stage.default
                properties[stage.name] = field
            schema["additionalProperties"] = False

        return extend


def _tunable(names: list[str]) -> list[str]:
    known = registry.tunable_names()
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"unknown stage {unknown[0]!r} (expected one of {list(known)})")
    if len(set(names)) != len(names):
        raise ValueError("repeated stages")
    return names


def _names_schema(schema: dict[str, Any]) -> None:
    schema["items"] = {"type": "string", "enum": list(registry.tunable_names())}
    schema["maxItems"] = len(registry.tunable_names())


#: A list of tunable stage names (distinct), checked against the registry at request time.
StageNames = Annotated[list[Annotated[str, Field(max_length=64)]], AfterValidator(_tunable),
                       Field(json_schema_extra=_names_schema)]
