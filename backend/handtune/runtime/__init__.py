"""The decoder at home: load a signed export, verify it, run it frame by frame
(docs/formats.md, "Signed export"; docs/design.md, "Live").

Imports numpy and the standard library only (no FastAPI, viser, scipy or the store): a
take-home unit needs nothing else. ``Runtime.load("unit.json", "pub.pem")`` refuses an
unsigned or tampered file, or one signed by another key, with a :class:`UnitError` naming
what is wrong; ``Runtime.step(features)`` gives exactly the live loop's command for the same
frames. ``python -m handtune.runtime unit.json --key pub.pem --lsl-in NAME --lsl-out NAME``
runs it as a process of its own on LSL.
"""

from .core import Runtime, load_keys, read_unit_file
from .unit import UnitError, read_unit

__all__ = ["Runtime", "UnitError", "load_keys", "read_unit", "read_unit_file"]
