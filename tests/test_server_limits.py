"""The server against what a page sends (issue 19, items 12 and 13), and its callback threads.

- A websocket that sends garbage frames costs one line of the server's log per
  connection, and the server goes on serving pages (a real ``globloc serve`` and a raw
  ``websockets`` client on loopback).
- An upload over its limit is refused as its bytes arrive: the declared size is over
  (a real browser uploading 50 MB), or the bytes received pass the limit (a client that
  lies about its size); the server never holds more than the limit plus one part.
- `app.pool.Pool`: callback threads end when idle, so thread counts come back down.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import subprocess
import threading
import urllib.request
from types import SimpleNamespace
from typing import Any

import pytest

from app import wire
from app.pool import Pool
from localizer import limits
from tests.serve_process import start_serve
from tests.wait import wait_until


# ---------------------------------------------------------------------- the pool
def test_pool_threads_end_when_idle_and_results_come_back() -> None:
    pool = Pool(max_threads=4, idle_s=0.2)
    gate = threading.Event()
    futures = [pool.submit(lambda k=k: gate.wait(10) and k) for k in range(6)]
    wait_until(lambda: pool.threads == 4, what="four busy threads")  # the cap, though six wait
    gate.set()
    assert [f.result(timeout=10) for f in futures] == list(range(6))
    failing = pool.submit(lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        failing.result(timeout=10)
    wait_until(lambda: pool.threads == 0, what="the idle threads to end")
    assert pool.submit(lambda: "again").result(timeout=10) == "again"  # a new thread when needed
    pool.shutdown(wait=True)
    assert pool.threads == 0
    with pytest.raises(RuntimeError, match="after shutdown"):
        pool.submit(lambda: None)


# ---------------------------------------------------------------------- garbage frames
GARBAGE: dict[str, list[bytes | str]] = {
    "bytes": [b"\x00garbage", b"\xff" * 64, os.urandom(4096)],
    "text": ["not msgpack", "{}"],
    "unknown type": [b"\x81\xa4type\xa3Foo"] * 3,
    "bad fields": [b"\x82\xa4type\xb3ViewerCameraMessage\xa3bad\x01"] * 3,
}


async def _send_garbage(port: int) -> int:
    import viser
    from websockets.asyncio.client import connect

    for frames in GARBAGE.values():
        async with connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],  # type: ignore[list-item]
                           max_size=None, open_timeout=30) as ws:
            for frame in frames * 5:
                try:
                    await ws.send(frame)
                except Exception:  # the server closed it: that is allowed
                    break
            with contextlib.suppress(Exception):
                await asyncio.wait_for(ws.wait_closed(), 30)
    return len(GARBAGE)


CAMERA = {"type": "ViewerCameraMessage", "wxyz": [1, 0, 0, 0], "position": [0, 0, 5], "fov": 1.0, "near": 0.01,
          "far": 100.0, "image_height": 100, "image_width": 100, "look_at": [0, 0, 0], "up_direction": [0, 0, 1]}


def _server_messages(frame: bytes) -> list[dict[str, Any]]:
    """The messages in one server frame (viser: two sizes, zstd msgpack, raw buffers)."""
    import msgspec
    import zstandard

    size, packed = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16:16 + packed], max_output_size=size)
    return list(msgspec.msgpack.decode(inner)["messages"])


async def _send_bad_values(port: int) -> int:
    """A page that connects as viser's does, then sends a number field ``"abc"``, ten times."""
    import msgspec
    import viser
    from websockets.asyncio.client import connect

    async with connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],  # type: ignore[list-item]
                       max_size=None, open_timeout=30) as ws:
        await ws.send(msgspec.msgpack.encode(CAMERA))
        number = None
        while number is None:  # the tab's widgets arrive once its session is built
            frame = await asyncio.wait_for(ws.recv(), 120)
            assert isinstance(frame, bytes)
            number = next((m["uuid"] for m in _server_messages(frame) if m.get("type") == "GuiNumberMessage"), None)
        for _ in range(10):
            await ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": number,
                                                  "updates": {"value": "abc"}}))
        await ws.send(msgspec.msgpack.encode(CAMERA))
        await asyncio.sleep(0.5)  # let the server handle them before the connection closes
    return 1


def test_garbage_frames_cost_one_line_per_connection_and_the_server_goes_on() -> None:
    proc, port = start_serve(stderr=subprocess.PIPE)
    try:
        connections = asyncio.run(_send_garbage(port)) + asyncio.run(_send_bad_values(port))
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=30) as page:  # still serves the page
            assert page.status == 200 and b"<html" in page.read().lower()
        assert proc.poll() is None
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=30)
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) <= connections, err
    assert "Traceback" not in err, err
    assert all(line.startswith("globloc: warning: ") for line in lines), err


# ---------------------------------------------------------------------- uploads: bytes that lie
class _Connection:
    def __init__(self) -> None:
        self.handlers: dict[type, list[Any]] = {}
        self.sent: list[Any] = []

    def register_handler(self, cls: type, fn: Any) -> None:
        self.handlers.setdefault(cls, []).append(fn)

    def queue_message(self, message: Any) -> None:
        self.sent.append(message)


def test_an_upload_passing_its_limit_while_it_arrives_is_dropped_at_once() -> None:
    from viser._messages import FileTransferPart, FileTransferStartUpload, RemoveNotificationMessage

    connection = _Connection()
    transfers: dict[str, dict[str, Any]] = {}
    client = SimpleNamespace(_websock_connection=connection, gui=SimpleNamespace(_current_file_upload_states=transfers))
    refused: list[str] = []
    with limits.override(record_bytes=1000):
        wire.guard_uploads(client, {"yaml-button": "record_bytes"}, refused.append)  # type: ignore[arg-type]
        (on_start,), (on_part,) = connection.handlers[FileTransferStartUpload], connection.handlers[FileTransferPart]
        # It claims 10 bytes (under the limit) and sends 600 a part: viser's handler stored each.
        transfers["t1"] = {"filename": "m.yaml", "total_bytes": 10, "transferred_bytes": 0, "parts": {}}
        on_start(0, FileTransferStartUpload("yaml-button", "t1", "m.yaml", "text/yaml", 5, 10))
        held = []
        for k in range(5):
            state = transfers.get("t1")
            if state is None:
                break
            state["parts"][k] = b"x" * 600
            state["transferred_bytes"] += 600
            held.append(state["transferred_bytes"])
            on_part(0, FileTransferPart("yaml-button", "t1", k, b"x" * 600))
        assert "t1" not in transfers and max(held) <= 1000 + 600  # the limit plus one part, never more
        assert refused == ["m.yaml: the upload passed 1200 bytes, over the limit of 1000 bytes (--max-record-bytes)"]
        assert any(isinstance(m, RemoveNotificationMessage) for m in connection.sent)
        # The declared size alone is enough to refuse, before any part.
        transfers["t2"] = {"filename": "big.png", "total_bytes": 3 * 10**9, "transferred_bytes": 0, "parts": {}}
        on_start(0, FileTransferStartUpload("other", "t2", "big.png", "image/png", 2000, 3 * 10**9))
        assert "t2" not in transfers
        assert refused[-1].startswith("big.png: the upload has 3000000000 bytes, over the limit of ")
        assert refused[-1].endswith("(--max-file-bytes)")
