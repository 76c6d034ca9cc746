"""Work-arounds for viser 1.1.1, each with its cause; nothing else in `app` reaches into viser.

**Ghost uploads.** viser acknowledges each uploaded chunk with a ``FileTransferPartAck``
queued on the server-wide, persistent message buffer (``GuiApi._handle_file_transfer_part``).
A page loaded later replays those acks; its upload button then finds an upload it never
started and notifies "Uploading undefined (0.1K) File uploaded successfully" (the ack
carries no file name). `forget_upload_acks` drops the acks that every connected page has
already received, so a later page replays none.
"""

from __future__ import annotations

import viser
from viser._messages import FileTransferPartAck


def forget_upload_acks(server: viser.ViserServer) -> int:
    """Remove delivered upload acks from ``server``'s replay buffer; returns how many.

    An ack that a connected page has not consumed yet stays (it drives that page's upload
    progress); call again later for it. Does nothing on a viser without that buffer.
    """
    buffer = getattr(getattr(server, "_websock_server", None), "_broadcast_buffer", None)
    if buffer is None or not hasattr(buffer, "pop_message_locked"):
        return 0
    with buffer.buffer_lock:
        floor = min(buffer.generator_cursors.values(), default=None)
        ids = [i for i, m in buffer.message_from_id.items()
               if isinstance(m, FileTransferPartAck) and (floor is None or i <= floor)]
        for i in ids:
            buffer.pop_message_locked(i)
    return len(ids)
