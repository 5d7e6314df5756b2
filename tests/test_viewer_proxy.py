"""What a viewer may send to viser, which runs in the live loop's process (issue 30, item 5):
messages bounded in size and rate at the proxy, so that none of it is unpacked beside the
loop; viser's own small messages pass."""

from __future__ import annotations

import pytest
import viser
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from handtune.api import Settings
from handtune.api.routes.viewer_proxy import (
    CLIENT_BURST,
    CLIENT_BYTES_PER_S,
    CLIENT_MESSAGES_PER_S,
    MAX_CLIENT_MESSAGE,
    ClientBudget,
)
from handtune.api.server import free_port, serve_in_thread


def _camera() -> bytes:
    import msgspec
    from viser._messages import ViewerCameraMessage

    message = ViewerCameraMessage(wxyz=(1.0, 0.0, 0.0, 0.0), position=(0.0, 0.0, 1.0), fov=1.0,
                                  near=0.01, far=100.0, image_height=480, image_width=640,
                                  look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0))
    return msgspec.msgpack.encode(message.as_serializable_dict())


CAMERA = _camera()


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_the_budget_bounds_size_bytes_and_messages():
    clock = FakeClock()
    budget = ClientBudget(clock)
    assert budget.refuse(MAX_CLIENT_MESSAGE) is None
    assert budget.refuse(MAX_CLIENT_MESSAGE + 1)[0] == 1009
    budget = ClientBudget(clock)
    sent = 0
    while budget.refuse(MAX_CLIENT_MESSAGE) is None:  # no time passes: the burst only
        sent += MAX_CLIENT_MESSAGE
    assert CLIENT_BURST - MAX_CLIENT_MESSAGE <= sent <= CLIENT_BURST
    clock.t += 1.0  # one second refills the sustained rate, no more
    refill = 0
    while budget.refuse(1024) is None:
        refill += 1024
    assert CLIENT_BYTES_PER_S - 2 * MAX_CLIENT_MESSAGE <= refill <= CLIENT_BYTES_PER_S
    budget = ClientBudget(clock)
    small = 0
    while budget.refuse(10) is None:
        small += 1
    assert small == CLIENT_MESSAGES_PER_S
    # a viewer at one camera update per frame (60 Hz, 300 bytes) is never refused
    budget = ClientBudget(clock)
    for _ in range(60 * 30):
        clock.t += 1 / 60
        assert budget.refuse(300) is None


@pytest.fixture(scope="module")
def viewer_url(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("viewer") / "data", port=0,
                        job_executor="thread", live=True, viser_port=free_port(),
                        frontend_dir=None)
    with serve_in_thread(settings) as running:
        yield running.url.replace("http://", "ws://") + "/viewer", running


def _open(viewer_url):
    url, running = viewer_url
    ws = connect(url, origin=running.url, additional_headers=running.headers,
                 subprotocols=[f"viser-v{viser.__version__}"], open_timeout=10, max_size=None)
    assert isinstance(ws.recv(timeout=10), bytes)  # viser's scene
    return ws


def _closed_code(ws) -> int:
    with pytest.raises(ConnectionClosed) as closed:
        while True:
            ws.recv(timeout=10)
    return closed.value.rcvd.code


def test_a_large_viewer_message_closes_the_connection(viewer_url):
    ws = _open(viewer_url)
    try:
        for _ in range(20):  # viser's own messages pass: the connection stays open
            ws.send(CAMERA)
        ws.ping().wait(10)
        ws.send(b"\x00" * (1024 * 1024))
        assert _closed_code(ws) == 1009
    finally:
        ws.close()


def test_a_flood_of_small_viewer_messages_closes_the_connection(viewer_url):
    ws = _open(viewer_url)
    try:
        try:
            for _ in range(10 * CLIENT_MESSAGES_PER_S):
                ws.send(CAMERA)  # what viser's client sends as its camera moves
        except ConnectionClosed:  # the close may arrive while we still send
            pass
        assert _closed_code(ws) == 1008
    finally:
        ws.close()
