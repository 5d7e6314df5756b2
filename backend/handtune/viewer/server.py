"""The viewer facade: a viser server on a fixed port with the hand, target hand and spheres."""

from __future__ import annotations

import errno
import threading
from collections.abc import Sequence
from typing import Any

import numpy as np
import viser

from handtune.evaluate.metrics import HOLD_WINDOW
from handtune.session import DOF_NAMES
from handtune.viewer.feedback import FeedbackSpheres, aligned
from handtune.viewer.hand import TARGET_BLUE, HandView


class Viewer:
    """The handtune viewer: a hand following the decoder, a translucent target hand and
    per-DOF feedback spheres on it, served by viser.

    Build with :meth:`start` (creates the server, binds exactly the asked port) or wrap an
    existing server with ``Viewer(server)``; the constructor only adds scene nodes.

    Args:
        server: a running viser server.
        dof_names: the DOFs :meth:`show`'s sequences carry (distinct names from
            :data:`DOF_NAMES`, in that order); the hand's other DOFs stay at rest.
        host: the host the server was asked to bind, for :attr:`url`.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        *,
        dof_names: Sequence[str] = DOF_NAMES,
        host: str | None = None,
    ) -> None:
        self.dof_names = tuple(dof_names)
        unknown = [d for d in self.dof_names if d not in DOF_NAMES]
        if unknown or len(set(self.dof_names)) != len(self.dof_names):
            raise ValueError(
                f"Viewer: dof_names {self.dof_names} must be distinct names from {DOF_NAMES}"
            )
        self.server = server
        self._host = host if host is not None else server.get_host()
        self._index = [DOF_NAMES.index(d) for d in self.dof_names]
        # show() may come from the live loop while stop() or a final rest frame comes from
        # another thread; uncontended, the lock costs well under a microsecond.
        self._lock = threading.Lock()
        self._stopped = False
        configure_scene(server)
        self.target = HandView(server, name="/target", color=TARGET_BLUE, opacity=0.3)
        self.target.visible = False
        self.hand = HandView(server, name="/hand")
        self.spheres = FeedbackSpheres(server, self.dof_names, hand=self.hand)

    @classmethod
    def start(
        cls,
        host: str = "127.0.0.1",
        port: int = 8080,
        *,
        dof_names: Sequence[str] = DOF_NAMES,
        label: str | None = "handtune",
    ) -> Viewer:
        """Start a viser server on exactly ``host:port`` (port 0: any free port).

        Raises:
            OSError: ``errno.EADDRINUSE`` when the port cannot be bound. viser itself would
                silently serve on the next free port instead (viser/infra/_infra.py,
                ``start_server`` tries port, port + 1, ...); that server is stopped before
                raising. (viser's ``_VISER_PORT_OVERRIDE`` variable also counts as a miss.)
        """
        server = viser.ViserServer(host=host, port=port, label=label, verbose=False)
        bound = server.get_port()
        if port != 0 and bound != port:
            server.stop()
            raise OSError(
                errno.EADDRINUSE,
                f"viewer: cannot bind {host}:{port} (in use; viser fell back to {bound}, "
                "now stopped). Free the port or configure another viewer port.",
            )
        try:
            return cls(server, dof_names=dof_names, host=host)
        except BaseException:
            server.stop()
            raise

    @property
    def port(self) -> int:
        """The port the server is bound to."""
        return self.server.get_port()

    @property
    def url(self) -> str:
        """The viewer page's address, e.g. ``http://127.0.0.1:8080/`` (a wildcard bind
        address is reported as ``localhost``)."""
        host = self._host
        if host in ("", "0.0.0.0", "::"):
            host = "localhost"
        elif ":" in host:
            host = f"[{host}]"
        return f"http://{host}:{self.port}/"

    def show(self, values: Any, target: Any = None, window: float = HOLD_WINDOW) -> None:
        """Show one frame: the hand at ``values`` (a decoder output or command), the target
        hand at ``target`` (hidden when None), and the feedback spheres for the two.

        Args:
            values: (D,) in :attr:`dof_names` order, or DOF name -> value (missing 0).
                Non-finite -> 0, clipped to [-1, 1] (see :func:`~handtune.viewer.pose.pose`).
            target: like ``values``, or None; a NaN entry means no target for that DOF
                (grey sphere, target hand at rest there).
            window: half-width of the feedback window (the paper's ±5 %: 0.05).

        Sends only what changed, grouped (``server.atomic()``) so clients apply the frame at
        once. After :meth:`stop` it does nothing.
        """
        with self._lock:
            if not self._stopped:
                self._show(values, target, window)

    def _show(self, values: Any, target: Any, window: float) -> None:
        command = aligned(values, self.dof_names, "Viewer.show values")
        full = [0.0] * len(DOF_NAMES)
        for k, i in enumerate(self._index):
            full[i] = command[k]
        hand = self.hand.pending(full)
        target_changes = None
        if target is not None:
            goal = aligned(target, self.dof_names, "Viewer.show target")
            for k, i in enumerate(self._index):
                full[i] = goal[k]
            target_changes = self.target.pending(full)
        spheres = self.spheres.pending(command, None if target is None else goal, window)
        if not (hand[1] or spheres or (target_changes is not None and target_changes[1])
                or self.target.visible != (target is not None)):
            # Nothing to send: record the values, skip atomic() (its end wakes viser's loop).
            self.hand.apply(hand)
            if target_changes is not None:
                self.target.apply(target_changes)
            return
        with self.server.atomic():
            self.hand.apply(hand)
            if target_changes is not None:
                self.target.apply(target_changes)
            self.target.visible = target is not None
            self.spheres.apply(spheres)

    def stop(self) -> None:
        """Stop the viser server (clients disconnect). Idempotent."""
        with self._lock:
            if not self._stopped:
                self._stopped = True
                self.server.stop()


def configure_scene(server: viser.ViserServer) -> None:
    """Theme (no share button, no logo), +z up, lights, a floor grid, and an initial camera
    on the hand (about 0.5 m away, 45° field of view: the 0.2 m hand fills the view).

    No shadows and no environment map, a hemisphere light instead: where WebGL is drawn in
    software (a clinic laptop without a graphics card) they cost most of each frame, 83 ms
    with both against 29 ms without, measured in headless chromium (bench/page.py).
    """
    server.gui.configure_theme(show_share_button=False, show_logo=False)
    server.gui.add_markdown(
        "Solid hand: decoder. Translucent hand: target. Spheres: green within the window "
        "of the target, red outside, grey without a target."
    )
    scene = server.scene
    scene.set_up_direction("+z")
    scene.configure_environment_map(hdri=None)
    scene.configure_default_lights(enabled=True, cast_shadow=False)
    scene.add_light_hemisphere("/lights/sky", sky_color=(255, 255, 255),
                               ground_color=(120, 110, 100), intensity=1.2)
    scene.add_light_directional("/lights/key", intensity=1.0, wxyz=(0.88, 0.28, -0.36, 0.12))
    scene.add_grid("/floor", width=1.0, height=1.0, cell_size=0.02, section_size=0.1,
                   position=(0.0, 0.0, -0.16))
    camera = server.initial_camera
    camera.look_at = (0.07, 0.0, 0.0)
    camera.position = (0.20, 0.31, 0.16)
    camera.up = (0.0, 0.0, 1.0)
    camera.fov = float(np.radians(45.0))
