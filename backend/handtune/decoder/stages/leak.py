"""The leaky mode's leak (docs/design.md, "Control"): a velocity command leaks back to rest
at ``leak`` per second. A parameter the control reads (``where="mode"``), not a stage of the
chain itself; not tuned."""

from __future__ import annotations

from .registry import Stage, register

LEAK_MAX = 10.0  # 1/s; at 30 Hz a tick leaks at most a third of the command
DEFAULT_LEAK = 1.0

STAGE = register(Stage(
    name="leak", label="leak (leaky mode)", where="mode",
    description=f"the leaky mode's leak in [0, {LEAK_MAX}] per second",
    default=DEFAULT_LEAK, minimum=0.0, maximum=LEAK_MAX, heading="leak",
))
