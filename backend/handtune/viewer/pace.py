"""The 3D hand's pace in a browser that draws WebGL in software: ``pace.js`` beside this module
(it says why and how), put first into viser's page by the viewer proxy
(:mod:`handtune.api.routes.viewer_proxy`)."""

from __future__ import annotations

from functools import cache
from importlib.resources import files


@cache
def pace_script() -> bytes:
    """The text of ``pace.js``, to inline in a ``<script>`` element (it holds no ``</script>``)."""
    script = files("handtune.viewer").joinpath("pace.js").read_bytes()
    if b"</script" in script.lower():
        raise ValueError("viewer/pace.js must not contain '</script' (it is inlined)")
    return script
