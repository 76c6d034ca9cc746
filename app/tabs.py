"""Which browser tab a page belongs to: an id the tab keeps in its ``sessionStorage``.

viser 1.1.1 makes a new client for every websocket, so a reload is a new client too.
A tab's ``sessionStorage`` is its own (no other tab sees it) and survives a reload, so
the tab keeps a random id there and `tab_id` reads it: viser can run a line of
JavaScript on one page (`app.compat.run_javascript`) and read that page's
``localStorage`` (`viser.ClientHandle.local_storage`), so the line copies the tab's id
(made on its first page) into a ``localStorage`` key named after the client, and
`tab_id` reads it back and removes it. `app.server.GloblocApp` keeps one
`app.session.Session` per id.
"""

from __future__ import annotations

import json
import re
import secrets

import viser

from . import compat

#: The tab's id in its sessionStorage.
SESSION_KEY = "globloc-tab"
#: How long a page may take to answer (a busy machine renders slowly).
ANSWER_S = 10.0
_ID = re.compile(r"[A-Za-z0-9_-]{16,64}")

_COPY_ID = """try {{
  var id = sessionStorage.getItem({key});
  if (!id || !/^[A-Za-z0-9_-]{{16,64}}$/.test(id)) {{ id = {fresh}; sessionStorage.setItem({key}, id); }}
  localStorage.setItem({slot}, id);
}} catch (e) {{}}"""


def new_id() -> str:
    """A fresh tab id (URL-safe, 128 bits)."""
    return secrets.token_urlsafe(16)


def _slot(client: viser.ClientHandle) -> str:
    return f"globloc-tab-of-{client.client_id}"


def tab_id(client: viser.ClientHandle, timeout: float = ANSWER_S) -> str | None:
    """The id of ``client``'s tab, made now if the tab has none.

    ``None`` when the page does not answer in ``timeout`` seconds or keeps no storage
    (then it is a new tab).
    """
    slot = _slot(client)
    compat.run_javascript(client, _COPY_ID.format(
        key=json.dumps(SESSION_KEY), fresh=json.dumps(new_id()),
        slot=json.dumps(compat.LOCAL_STORAGE_PREFIX + slot)))
    try:
        value = client.local_storage.get_item(slot, timeout=timeout)
    except (RuntimeError, TimeoutError):
        return None
    client.local_storage.remove_item(slot)
    return value if value is not None and _ID.fullmatch(value) else None


def set_tab_id(client: viser.ClientHandle, tab: str) -> None:
    """Give ``client``'s tab the id ``tab`` (a duplicated tab gets its own)."""
    compat.run_javascript(client, f"try {{ sessionStorage.setItem({json.dumps(SESSION_KEY)}, "
                                  f"{json.dumps(tab)}); }} catch (e) {{}}")
