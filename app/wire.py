"""What arrives over a page's websocket, checked before any panel sees it (issue 19).

**Uploads.** viser's upload button sends a file as a ``FileTransferStartUpload`` (name
and declared size) and then 512 KiB ``FileTransferPart`` messages, without waiting for
acks, and hands the panel the bytes only once they are all in (a 50 MB file was refused
after 29 s). `guard_uploads` refuses a transfer as soon as its declared size, or the
bytes received so far, pass the upload's limit (`localizer.limits`): viser's buffer for
it is dropped (later parts are ignored), the page's upload progress is closed, and the
page gets one line. So the server never holds more than the limit plus one part.

**Unreadable frames.** viser closes a connection whose frame it cannot decode, and
websockets logs that with a traceback ("connection handler failed"); a frame that
decodes but whose values a handler cannot take (a slider's value of ``"abc"``) fails in
an asyncio task of its own, logged with a traceback per frame while the connection
stays open; viser also warns about each frame whose fields do not match their types.
`quiet_bad_frames` makes all that one line per connection (tracebacks with
``GLOBLOC_DEBUG`` set) and the warnings silent: a hostile page cannot fill the log.
"""

from __future__ import annotations

import asyncio
import logging
import os
import sys
import warnings
from collections.abc import Callable, Mapping
from typing import Any

import viser
from viser._messages import FileTransferPart, FileTransferPartAck, FileTransferStartUpload, RemoveNotificationMessage

from localizer import limits
from localizer.errors import one_line

#: The limit (`localizer.limits` name) of an upload whose button has no other.
DEFAULT_LIMIT = "file_bytes"


def guard_uploads(client: viser.ClientHandle, limit_of: Mapping[str, str],
                  refuse: Callable[[str], None]) -> None:
    """Refuse ``client``'s uploads over their limit while they arrive.

    ``limit_of`` maps an upload button's id (``handle._impl.uuid``) to the name of its
    limit (`DEFAULT_LIMIT` for others); ``refuse(line)`` tells the page why.
    """
    connection = client._websock_connection
    transfers = client.gui._current_file_upload_states

    def limit(button: str | None) -> tuple[str, int]:
        name = limit_of.get(button or "", DEFAULT_LIMIT)
        return name, int(getattr(limits.active(), name))

    def drop(button: str | None, transfer: str, size: int, what: str) -> None:
        state = transfers.pop(transfer, None)
        if state is None:
            return
        name, _ = limit(button)
        total = int(state["total_bytes"]) if isinstance(state["total_bytes"], int) else 0
        # Close the page's own progress notice (and enable its button again): viser's
        # page waits for acks up to the declared size, which will never come now.
        connection.queue_message(FileTransferPartAck(source_component_uuid=button, transfer_uuid=transfer,
                                                     transferred_bytes=max(total, 0), total_bytes=max(total, 0)))
        connection.queue_message(RemoveNotificationMessage(uuid=f"upload-{transfer}"))
        refuse(f"{one_line(str(state['filename']), 80)}: {what} {size} bytes, {limits.over(name, 'bytes')}")

    def on_start(_client_id: int, message: FileTransferStartUpload) -> None:
        _, most = limit(message.source_component_uuid)
        size = message.size_bytes
        if not isinstance(size, int) or size < 0 or size > most:
            drop(message.source_component_uuid, message.transfer_uuid, size if isinstance(size, int) else -1,
                 "the upload has")

    def on_part(_client_id: int, message: FileTransferPart) -> None:
        state = transfers.get(message.transfer_uuid)
        if state is None:
            return
        _, most = limit(message.source_component_uuid)
        received = int(state["transferred_bytes"])
        if received > most:
            drop(message.source_component_uuid, message.transfer_uuid, received, "the upload passed")

    # After viser's own handlers (registered when the client connected): they made the
    # transfer's buffer, or stored the part, that these look at.
    connection.register_handler(FileTransferStartUpload, on_start)
    connection.register_handler(FileTransferPart, on_part)


class _OneLine(logging.Filter):
    """A failed websocket connection in one line: what it sent, not viser's traceback."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.exc_info and record.exc_info[1] is not None and not os.environ.get("GLOBLOC_DEBUG"):
            err = record.exc_info[1]
            record.msg = "globloc: warning: closed a connection that sent a message the server cannot read (%s)"
            record.args = (_summary(err),)
            record.exc_info, record.exc_text = None, None
        return True


_ONE_LINE = _OneLine()


def _summary(err: BaseException) -> str:
    return one_line(f"{type(err).__name__}: {err}" if str(err) else type(err).__name__, 160)
#: Connections whose failed message was reported already (one line each).
_REPORTED: set[int] = set()


def _client_of(err: BaseException) -> int | None:
    """The connection whose incoming message raised ``err`` (viser's handler names it)."""
    tb = err.__traceback__
    while tb is not None:
        if tb.tb_frame.f_code.co_name == "_handle_incoming_message":
            client_id = tb.tb_frame.f_locals.get("client_id")
            return client_id if isinstance(client_id, int) else None
        tb = tb.tb_next
    return None


def _on_loop_error(loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
    err = context.get("exception")
    client_id = _client_of(err) if isinstance(err, BaseException) else None
    if not isinstance(err, BaseException) or client_id is None or os.environ.get("GLOBLOC_DEBUG"):
        loop.default_exception_handler(context)
        return
    if client_id in _REPORTED:
        return
    if len(_REPORTED) > 10_000:
        _REPORTED.clear()
    _REPORTED.add(client_id)
    print(f"globloc: warning: connection {client_id} sent a message the server cannot take "
          f"({_summary(err)}); its later ones are not reported",
          file=sys.stderr, flush=True)


def quiet_bad_frames(server: viser.ViserServer) -> None:
    """One line per connection that sends unreadable frames (the logger and warnings: process-wide)."""
    logger = logging.getLogger("websockets.server")
    if _ONE_LINE not in logger.filters:
        logger.addFilter(_ONE_LINE)
    server._event_loop.call_soon_threadsafe(server._event_loop.set_exception_handler, _on_loop_error)
    warnings.filterwarnings("ignore", message=r"\[viser\] .* does not match annotation", category=UserWarning)
    # A page gone before its answer came (a closed tab, a client that never reads).
    warnings.filterwarnings("ignore", message=r"Queued a \w+ on a closed connection", category=UserWarning)
