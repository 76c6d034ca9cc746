"""Copy buttons: a long command or snippet behind one button, copied exactly to the clipboard.

viser draws HTML as given; the button's inline handler copies the text of its
``data-copy`` attribute (the Clipboard API on ``localhost``/HTTPS, else a selected textarea
and ``execCommand("copy")``, which also works on a plain-HTTP robot address) and says
"Copied" for a moment. The text is escaped, so any command shows and copies verbatim.
"""

from __future__ import annotations

import html

_COPY_JS = (
    "(function(b){var t=b.getAttribute('data-copy');"
    "function done(){var l=b.textContent;b.textContent='Copied \\u2713';setTimeout(function(){b.textContent=l;},1500);}"
    "function old(){var a=document.createElement('textarea');a.value=t;a.style.position='fixed';a.style.opacity='0';"
    "document.body.appendChild(a);a.select();try{document.execCommand('copy');}finally{a.remove();}done();}"
    "if(navigator.clipboard&&window.isSecureContext){navigator.clipboard.writeText(t).then(done,old);}else{old();}"
    "})(this)"
)
_BUTTON_STYLE = ("cursor:pointer;border:1px solid #228be6;background:#e7f5ff;color:#1c7ed6;border-radius:4px;"
                 "padding:2px 10px;font-size:0.8rem;margin:2px 0 6px 0")


def copy_block(label: str, text: str) -> str:
    """HTML of a button labelled ``label`` that copies ``text`` (kept in an attribute, not shown twice)."""
    return (f'<div class="globloc-copy"><button type="button" style="{_BUTTON_STYLE}" '
            f'aria-label="{html.escape(label)}" data-copy="{html.escape(text, quote=True)}" '
            f'onclick="{html.escape(_COPY_JS)}">{html.escape(label)}</button></div>')
