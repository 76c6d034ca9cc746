"""Work-arounds for viser 1.1.1, each with its cause; nothing else in `app` reaches into viser.

**JavaScript on one page.** viser runs JavaScript that the server sends in a
``RunJavascriptMessage`` (it loads plotly that way, `GuiApi.add_plotly`), but has no public
call for it. `run_javascript` queues one on a single client's connection; `app.tabs`
uses it to read the tab's ``sessionStorage``.

**localStorage keys.** `viser.ClientHandle.local_storage` prefixes every key with
`LOCAL_STORAGE_PREFIX` in the browser (``MessageHandler.tsx``); JavaScript that writes a
key for Python to read must use it too.

Ghost uploads (a later page replaying another page's upload acks) are gone by
construction: each tab's widgets are its own client's, so their acks go only to it.
"""

from __future__ import annotations

import viser
from viser._messages import RunJavascriptMessage

#: The prefix of the keys that `viser.ClientHandle.local_storage` reads and writes.
LOCAL_STORAGE_PREFIX = "viser-user:"


def run_javascript(client: viser.ClientHandle, source: str) -> None:
    """Run ``source`` once on ``client``'s page (after what was queued for it before)."""
    client._websock_connection.queue_message(RunJavascriptMessage(source=source))
    client.flush()
