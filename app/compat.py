"""Work-arounds for viser 1.1.1, each with its cause; nothing else in `app` reaches into viser.

**JavaScript on one page.** viser runs JavaScript that the server sends in a
``RunJavascriptMessage`` (it loads plotly that way, `GuiApi.add_plotly`), but has no public
call for it. `run_javascript` queues one on a single client's connection; `app.tabs`
uses it to read the tab's ``sessionStorage``.

**localStorage keys.** `viser.ClientHandle.local_storage` prefixes every key with
`LOCAL_STORAGE_PREFIX` in the browser (``MessageHandler.tsx``); JavaScript that writes a
key for Python to read must use it too.

**A fold that opens out of sight.** viser opens a folder in the browser only (``Folder.tsx``),
with no event to Python, and does not scroll to it: a fold near the bottom of the panel
opens below the visible area at 1366 x 768 and nothing seems to happen.
`scroll_into_view_on_open` adds a listener to the page that, once such a fold has opened
and its height is still, scrolls it into view.

Ghost uploads (a later page replaying another page's upload acks) are gone by
construction: each tab's widgets are its own client's, so their acks go only to it.
"""

from __future__ import annotations

import json

import viser
from viser._gui_handles import GuiModalHandle as GuiModalHandle  # not exported by `viser`; for types
from viser._messages import RunJavascriptMessage

#: The prefix of the keys that `viser.ClientHandle.local_storage` reads and writes.
LOCAL_STORAGE_PREFIX = "viser-user:"


def run_javascript(client: viser.ClientHandle, source: str) -> None:
    """Run ``source`` once on ``client``'s page (after what was queued for it before)."""
    client._websock_connection.queue_message(RunJavascriptMessage(source=source))
    client.flush()


_SCROLL_JS = """(function(title){
  const seen = (window.__globlocScrollOnOpen = window.__globlocScrollOnOpen || {});
  if (seen[title]) return;
  seen[title] = true;
  document.addEventListener('click', function(ev){
    const head = ev.target instanceof Element ? ev.target.closest('.mantine-Paper-root') : null;
    if (!head || !head.querySelector(':scope > svg') || !head.textContent.startsWith(title)) return;
    const fold = head.parentElement;
    let last = -1, still = 0, frames = 0;
    const step = function(){
      const h = fold.getBoundingClientRect().height;
      still = (Math.abs(h - last) < 0.5) ? still + 1 : 0;
      last = h;
      if (!head.querySelector('svg.tabler-icon-chevron-up')) return;  // it closed
      if (still >= 4 || ++frames > 240) { fold.scrollIntoView({block: 'nearest'}); return; }
      requestAnimationFrame(step);
    };
    requestAnimationFrame(step);
  });
})(%s)"""


def scroll_into_view_on_open(client: viser.ClientHandle, title: str) -> None:
    """On ``client``'s page, scroll a folder whose title starts with ``title`` into view when opened."""
    run_javascript(client, _SCROLL_JS % json.dumps(title))
