"""Copy buttons: a long command or snippet behind one button, copied exactly to the clipboard.

viser draws HTML as given; the button's inline handler copies the text of the hidden
``<pre>`` beside it (the Clipboard API on ``localhost``/HTTPS, else a selected textarea
and ``execCommand("copy")``, which also works on a plain-HTTP robot address) and says
"Copied" for a moment. The text is escaped, so any command shows and copies verbatim.
"""

from __future__ import annotations

import html

_COPY_JS = (
    "(function(b){var t=b.parentNode.querySelector('pre').textContent;"
    "function done(){var l=b.textContent;b.textContent='Copied \\u2713';setTimeout(function(){b.textContent=l;},1500);}"
    "function old(){var a=document.createElement('textarea');a.value=t;a.style.position='fixed';a.style.opacity='0';"
    "document.body.appendChild(a);a.select();try{document.execCommand('copy');}finally{a.remove();}done();}"
    "if(navigator.clipboard&&window.isSecureContext){navigator.clipboard.writeText(t).then(done,old);}else{old();}"
    "})(this)"
)
_BUTTON_STYLE = ("cursor:pointer;border:1px solid #228be6;background:#e7f5ff;color:#1c7ed6;border-radius:4px;"
                 "padding:2px 10px;font-size:0.8rem;margin:2px 0 6px 0")


def copy_block(label: str, text: str, show: bool = False) -> str:
    """HTML of a button labelled ``label`` that copies ``text``; ``show`` also shows the text, wrapped."""
    pre_style = ("white-space:pre-wrap;word-break:break-all;font-size:0.7rem;max-height:8em;overflow:auto;"
                 "margin:0;padding:4px;background:#f8f9fa;border-radius:4px") if show else "display:none"
    return (f'<div class="globloc-copy"><button type="button" style="{_BUTTON_STYLE}" '
            f'aria-label="{html.escape(label)}" onclick="{html.escape(_COPY_JS)}">{html.escape(label)}</button>'
            f'<pre style="{pre_style}">{html.escape(text)}</pre></div>')
