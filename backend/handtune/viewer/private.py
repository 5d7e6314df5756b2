"""The one place handtune uses viser's private API (the pinned viser 1.1.1).

Everything else in :mod:`handtune.viewer` uses viser's public API only; a viser upgrade is
checked here (each function falls back to the public API on any other version).
"""

from __future__ import annotations

from collections.abc import Callable

import viser

Wxyz = tuple[float, float, float, float]


def orientation_sender(frame: viser.FrameHandle) -> Callable[[Wxyz], None]:
    """A function that sets ``frame``'s orientation and queues it for clients.

    On viser 1.1.1 (the pinned version) it does what the public ``frame.wxyz = q`` setter
    does minus its np.allclose() check, which HandView has already made for all joints at
    once: that check is ~60 % of the setter's cost, and the setter runs up to 36 times per
    30 Hz tick. Any other viser version gets the public setter.
    """
    try:
        from viser._messages import SetOrientationMessage

        impl = frame._impl
        name, current, queue = impl.name, impl.wxyz, impl.api._queue_scene_message
        usable = viser.__version__ == "1.1.1" and current.shape == (4,)
    except (ImportError, AttributeError):
        usable = False
    if not usable:
        return lambda wxyz: setattr(frame, "wxyz", wxyz)

    def send(wxyz: Wxyz) -> None:
        current[:] = wxyz  # the handle's state, as the public setter keeps it
        queue(SetOrientationMessage(name, wxyz))

    return send
