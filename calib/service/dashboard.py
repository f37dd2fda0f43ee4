"""The service's dashboard: one self-contained page, ``calib/service/dashboard.html``, served at ``GET /``.

The page needs no token to load; it asks for one (a form; or ``/#token=TOKEN``, a fragment, which browsers
never send to a server: the page moves it to the tab's session storage and out of the address) and then
reads the API as any client does: the instruments, each one's latest calibration, the selected one's drift,
the recent jobs. Its script and style are inline, and its Content-Security-Policy allows those two (by their
sha256) and requests to its own server only: the page loads nothing from anywhere else.
"""

import base64
import hashlib
import html
import re
from importlib import resources

PAGE = "dashboard.html"


def _inline_hashes(page: str, tag: str) -> str:
    bodies = re.findall(rf"<{tag}>(.*?)</{tag}>", page, flags=re.S)
    return " ".join(f"'sha256-{base64.b64encode(hashlib.sha256(body.encode()).digest()).decode()}'"
                    for body in bodies)


def page(root_path: str = "") -> tuple[str, dict[str, str]]:
    """The dashboard's HTML and the headers it is served with (its Content-Security-Policy among them);
    ``root_path``: where a proxy serves the API (``--root-path``), which the page's requests start with (a
    ``<meta>`` the script reads, so that the script's hash stays the one of the file)."""
    text = resources.files(__package__).joinpath(PAGE).read_text(encoding="utf-8")
    text = text.replace('<meta name="calib-root" content="">',
                        f'<meta name="calib-root" content="{html.escape(root_path, quote=True)}">', 1)
    policy = "; ".join([
        "default-src 'none'",
        f"script-src {_inline_hashes(text, 'script')}",
        f"style-src {_inline_hashes(text, 'style')}",
        "connect-src 'self'",
        "img-src data:",
        "base-uri 'none'",
        "form-action 'none'",
        "frame-ancestors 'none'",
    ])
    headers = {"Content-Security-Policy": policy, "X-Content-Type-Options": "nosniff",
               "Referrer-Policy": "no-referrer", "Cache-Control": "no-store"}
    return text, headers


__all__ = ["page"]
