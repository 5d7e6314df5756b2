"""The live package's refusal (one module, so that the service and its call mix-ins import it
in one direction)."""

from __future__ import annotations

from ..errors import Refused


class LiveError(Refused):
    """A live request that cannot be served now (``status`` is the HTTP status to answer)."""
