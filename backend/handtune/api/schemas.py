"""Request and response bodies (pydantic, at the edge only; the store works on plain values
and :class:`~handtune.params.ParamSet`, whose bounds these models derive from)."""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from ..evaluate.optimize import DEFAULT_OBJECTIVE, OBJECTIVES
from ..movements import TRAINING
from ..params import GAIN_MAX, MODES, THRESHOLD_MAX
from .stage_fields import StageFields, StageNames

Threshold = Annotated[float, Field(ge=0.0, lt=THRESHOLD_MAX, allow_inf_nan=False,
                                   description=f"in [0, {THRESHOLD_MAX})")]
Gain = Annotated[float, Field(ge=0.0, le=GAIN_MAX, allow_inf_nan=False,
                              description=f"in [0, {GAIN_MAX}]")]
Mode = Literal[MODES]  # type: ignore[valid-type]
Objective = Literal[OBJECTIVES]  # type: ignore[valid-type]
MaxIncrease = Annotated[float | None, Field(ge=0.0, le=10.0, allow_inf_nan=False, description=(
    "search the intended weight for the largest unintended cut whose intended RMSE stays "
    "within (1 + X) x the KF's on the tuning trials; null: no constraint"))]
Reason = Annotated[str | None, Field(max_length=500, description="why, for the audit log")]


class Strict(BaseModel):
    """Request bodies: unknown fields, type coercion (``"5"`` for 5) and non-finite numbers
    are refused."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


# -- parameters ---------------------------------------------------------------------------
class ThresholdPair(Strict):
    pos: Threshold
    neg: Threshold


class GainPair(Strict):
    pos: Gain
    neg: Gain


class DofParams(StageFields, Strict):
    """One DOF; its output stages' fields come from the stage registry (:mod:`.stage_fields`)."""

    model_config = ConfigDict(extra="allow", strict=True, allow_inf_nan=False,
                              json_schema_extra=StageFields.schema_of_stages(False))
    name: str = Field(max_length=64)
    threshold: ThresholdPair
    gain: GainPair
    mode: Mode = "position"
    enabled: bool = True


class Params(BaseModel):
    version: int
    dofs: list[DofParams]


class ParamsPut(Strict):
    dofs: list[DofParams] = Field(max_length=32)
    reason: Reason = None


class ThresholdPatch(Strict):
    pos: Threshold | None = None
    neg: Threshold | None = None


class GainPatch(Strict):
    pos: Gain | None = None
    neg: Gain | None = None


class DofPatch(StageFields, Strict):
    """A partial update of one DOF, e.g. ``{"threshold": {"pos": 0.3}}``; a stage's field
    as in :class:`DofParams` (null: off where the stage allows it, else not changed)."""

    model_config = ConfigDict(extra="allow", strict=True, allow_inf_nan=False,
                              json_schema_extra=StageFields.schema_of_stages(True))
    stage_patch: ClassVar[bool] = True
    threshold: ThresholdPatch | None = None
    gain: GainPatch | None = None
    mode: Mode | None = None
    enabled: bool | None = None
    reason: Reason = None

    def changes(self) -> dict[str, Any]:
        """The fields given; a nullable stage given as null switches off."""
        out: dict[str, Any] = {}
        for key in ("threshold", "gain"):
            pair = getattr(self, key)
            if pair is not None:
                values = pair.model_dump(exclude_none=True)
                if values:
                    out[key] = values
        for key in ("mode", "enabled"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        return {**out, **self.stage_changes()}


MAX_VERSION = 2**62  # SQLite INTEGER is 64-bit


class Revert(Strict):
    version: int = Field(ge=1, le=MAX_VERSION)
    reason: Reason = None


class ApplyResult(Strict):
    """Apply an optimisation result, or one frontier point, as a new parameter version."""

    job: str = Field(max_length=64)
    point: int | None = Field(None, ge=0, description="frontier jobs: the point's index")
    reason: Reason = None


class Change(BaseModel):
    path: str
    old: Any
    new: Any


class HistoryEntry(BaseModel):
    version: int
    created: str
    actor: str
    source: str
    reason: str | None
    changes: list[Change]
    dofs: list[DofParams]


# -- sessions -----------------------------------------------------------------------------
class ChannelCounts(BaseModel):
    neural: int
    emg: int


class SessionOut(BaseModel):
    id: str
    created: str
    participant: str | None
    date: str | None
    channels: ChannelCounts
    n_channels: int
    n_samples: int
    n_trials: int
    dof_names: list[str]
    movements: list[str]
    rate_hz: float
    duration_s: float
    file: str | None = Field(description="the uploaded file's name (sanitised); None if simulated")
    source: Literal["upload", "simulate", "demo", "import", "recording", "recorded"] = Field(
        description=(
        "upload: a format-1 session file; import: a .mat or NinaPro file converted; recording: "
        "a raw recording whose features the server computed; simulate, demo: simulated; "
        "recorded: a cued recording made here (POST /api/recordings)"))
    notes: str | None = Field(None, description="the clinician's notes (PATCH to change)")
    size_bytes: int
    fingerprint: str | None = Field(None, description=(
        "Session.fingerprint(): a decoder file's session_fingerprint names this session "
        "(None for sessions stored before it existed)"))
    meta: dict[str, Any]


class SessionPatch(Strict):
    """Change what tells a session apart: who it is (``participant``) and the clinician's
    ``notes``; a field left out stays, ``""`` or null clears it. Audited."""

    participant: str | None = Field(None, max_length=120,
                                    description="the participant's name or study code")
    notes: str | None = Field(None, max_length=2000, description="free text, e.g. the visit")
    reason: Reason = None


class SimulateRequest(Strict):
    preset: str = Field("amputee-emg", max_length=64)
    seed: int = Field(0, ge=0, le=2**31 - 1)
    # At most ~240 MB of features (720 channels): the standard 4 x 5 s is ~75 MB.
    trials: int = Field(TRAINING.trials, ge=1, le=8, description="trials per movement")
    hold_s: float = Field(TRAINING.hold_s, gt=0.0, le=10.0, allow_inf_nan=False)


class Traces(BaseModel):
    start: int
    stop: int
    step: int
    rate_hz: float
    t_s: list[float]
    cue: dict[str, list[float]]
    features: dict[str, list[float]]
    trials: list[list[int]] = Field(description="[start, stop) of trial windows in the range")


# -- decoders -----------------------------------------------------------------------------
class TrainRequest(Strict):
    channels: int = Field(48, ge=1, le=1024)
    seed: int = Field(0, ge=0, le=2**31 - 1)
    protocol: Literal["paper", "nested"] = "paper"
    parameters_from: str | None = Field(None, max_length=64, description=(
        "recalibration: start from this decoder's current thresholds, gains, modes and "
        "stages (DOF by DOF) instead of the defaults"))


class Split(BaseModel):
    train: list[int]
    test: list[int] | None


class DecoderOut(BaseModel):
    id: str
    session: str | None
    created: str
    channels: int
    lag_samples: int
    lag_ms: float
    rate_hz: float
    dof_names: list[str]
    n_inputs: int
    selected: ChannelCounts
    selected_channels: list[int]
    split: Split
    seed: int | None
    protocol: str
    timings_s: dict[str, float]
    origin: Literal["trained", "imported"]
    params_version: int | None
    parameters_from: str | None = Field(None, description="recalibrated: whose parameters "
                                        "version 1 took")
    excluded_channels: list[int] | None = Field(None, description="feature columns training "
                                                "skipped (the session's excluded channels)")


class OptimizeRequest(Strict):
    mode: Literal["per_dof", "uniform", "gate"] | None = Field(None, description=(
        "per_dof: thresholds and gains per DOF (the paper's offline optimum); uniform: one "
        "threshold (the paper's online condition); gate: no dead zone, the movement gate "
        "tuned per DOF and a latch (the best online on the simulated participants, "
        "docs/simulator.md); default: gate when the decoder has its movement classifier, "
        "else per_dof"))
    protocol: Literal["paper", "nested"] | None = Field(
        None, description="default: the decoder's protocol")
    intended_weight: float = Field(1.0, gt=0.0, le=100.0, allow_inf_nan=False)
    unintended_weight: float = Field(1.0, gt=0.0, le=100.0, allow_inf_nan=False)
    apply: bool = Field(False, description="apply the result as a new parameter version")
    reason: Reason = None
    objective: Objective = Field(DEFAULT_OBJECTIVE, description=(
        "pooled: the pooled intended and unintended means; per-dof: the mean over DOFs of "
        "each DOF's intended and unintended means"))
    stages: StageNames = Field(default_factory=list, description=(
        "output stages to tune per DOF (the tunable stages of GET /api/limits)"))
    max_intended_increase: MaxIncrease = None
    criterion: Literal["tuning", "cv", "cv-bound"] = Field("cv-bound", description=(
        "what max_intended_increase is held to: the tuning trials' own change (tuning), also "
        "its cross-validated prediction (cv), also the upper end of its 80 % interval"))
    nested_tuning: Literal["inner", "training"] = Field("inner", description=(
        "nested protocol: tune an inner decoder on half of the training trials (inner), or "
        "the decoder on its own training trials (training)"))

    @field_validator("stages")
    @classmethod
    def _distinct_stages(cls, stages: list[str]) -> list[str]:
        if len(set(stages)) != len(stages):
            raise ValueError("repeated stages")
        return stages


class FrontierRequest(Strict):
    weights: list[Annotated[float, Field(gt=0.0, le=100.0, allow_inf_nan=False)]] = Field(
        default_factory=lambda: [0.5, 1.0, 1.5, 2.0, 3.0, 4.0], min_length=1, max_length=16)
    unintended_weight: float = Field(1.0, gt=0.0, le=100.0, allow_inf_nan=False)
    objective: Objective = DEFAULT_OBJECTIVE
    stages: StageNames = Field(default_factory=list)
    compare_stages: StageNames = Field(default_factory=list,
                                        description=(
        "a second curve beside the first, its points tuned with these output stages too "
        "(result key stages_points)"))

    @field_validator("stages", "compare_stages")
    @classmethod
    def _distinct_stages(cls, stages: list[str]) -> list[str]:
        if len(set(stages)) != len(stages):
            raise ValueError("repeated stages")
        return stages

    @field_validator("weights")
    @classmethod
    def _distinct(cls, weights: list[float]) -> list[float]:
        if len(set(weights)) != len(weights):
            raise ValueError("repeated weights: each point would be computed twice")
        return weights


# -- jobs and audit -----------------------------------------------------------------------
class Job(BaseModel):
    id: str
    kind: str
    state: Literal["queued", "running", "done", "failed"]
    progress: float
    message: str
    result: Any
    subject: str | None
    request: dict[str, Any]
    created: str
    updated: str


class AuditRow(BaseModel):
    id: int
    time: str
    actor: str
    source: str
    decoder: str
    version: int | None
    path: str
    old: Any
    new: Any
    reason: str | None
    user: str | None = Field(None, description="the signed-in account (None: none acted)")
    note: str | None = Field(None, description="what the client said about itself "
                             "(X-Handtune-Actor), never the user")
    kind: Literal["param", "event"] = Field("param", description=(
        "'param': a changed parameter leaf; 'event': sign-in, token, account, live, import"))
    prev_hash: str
    hash: str


class AuditCheck(BaseModel):
    ok: bool
    rows: int
    first_bad: int | None


class AuditProblem(BaseModel):
    key: str = Field(description="a stable name of the problem, e.g. 'version:dec-x/3:edited'")
    what: str


class AuditHead(BaseModel):
    """The chain's head, to keep outside the server (print it, add it to a ledger)."""

    seq: int | None
    time: str | None
    mac: str | None


class AuditStatus(BaseModel):
    """The full verification of the audit trail (docs/design.md, "Audit trail")."""

    ok: bool
    state: Literal["ok", "locked"] = Field(description=(
        "'locked': parameter changes are refused (423) until an admin acknowledges"))
    checked: str
    seals: int
    audit_rows: int
    versions: int
    decoders: int
    head: AuditHead | None
    key: dict[str, str | None]
    problems: list[AuditProblem]
    acknowledged: int = Field(description="problems an admin acknowledged earlier")
    first_bad: int | None
    sha256: AuditCheck


class AcknowledgeRequest(Strict):
    reason: str = Field(min_length=1, max_length=500, description="what was found and done")
    problems: list[str] | None = Field(None, max_length=100000, description=(
        "the problem keys the admin reviewed; when given and they changed meanwhile, 409"))


class Health(BaseModel):
    """Without the token only ``status`` and ``version``; with it also the counts."""

    status: Literal["ok"]
    version: str
    sessions: int | None = Field(None, description="only with the token")
    decoders: int | None = Field(None, description="only with the token")
    jobs_running: int | None = Field(None, description="only with the token")
    audit: Literal["locked"] | None = Field(None, description=(
        "present, 'locked', when the audit trail failed verification (at start or at a check "
        "since) and no admin has acknowledged it: parameter changes are refused meanwhile "
        "(GET /api/audit/status says what is wrong); absent while it verifies"))
