"""Optional output stages around the modification (docs/design.md, "Output stages"): the
registry (:mod:`.registry`) and one module per stage, registered here in their JSON order.
Each stage's module holds its formula, batch and per-tick forms and how it is tuned; every
consumer reads the registry, so adding a stage is one module imported below.
"""

from __future__ import annotations

import importlib

from .batch import (
    active_dofs,
    check_inputs,
    lacking_input,
    missing_input,
    modify_varying,
    no_input,
    stage_inputs,
    staged_command,
    staged_output,
    staged_thresholds,
)
from .context import DofContext, OutputTerm
from .registry import (
    WHERE,
    Stage,
    Term,
    Ticker,
    Tuning,
    chain,
    get,
    halving,
    names,
    off_arrays,
    register,
    stages,
    tunable,
    tunable_names,
    unregister,
    values_on,
)
from .whole import WholeTerm

# The built-in stages, in the order of their JSON keys (a DOF's object, the stages object);
# the order they act in is the registry's chain() (dominance acts before the latch, the
# movement gate before dominance).
BUILTIN = ("latch", "competition", "leak", "lock", "link", "dominance", "gate")
for _name in BUILTIN:
    importlib.import_module(f"{__name__}.{_name}")

__all__ = [
    "BUILTIN",
    "WHERE",
    "DofContext",
    "OutputTerm",
    "Stage",
    "Term",
    "Ticker",
    "Tuning",
    "WholeTerm",
    "active_dofs",
    "chain",
    "check_inputs",
    "get",
    "halving",
    "lacking_input",
    "missing_input",
    "modify_varying",
    "names",
    "no_input",
    "off_arrays",
    "register",
    "stage_inputs",
    "staged_command",
    "staged_output",
    "staged_thresholds",
    "stages",
    "tunable",
    "tunable_names",
    "unregister",
    "values_on",
]
