"""Every response's security headers, and the token check.

`Guard` is a plain ASGI middleware around the whole app (pages, API, static
files, docs, errors alike):

- it adds a Content-Security-Policy with no inline script (`page_csp`; a route
  may set its own, as /docs does with hashes), `X-Content-Type-Options: nosniff`,
  `X-Frame-Options: DENY` with `frame-ancestors 'none'`, and
  `Referrer-Policy: no-referrer`;
- with a token, every request needs `Authorization: Bearer TOKEN`, or the
  cookie the server sets (HttpOnly, SameSite=Strict) when a page is opened with
  `?token=TOKEN`; anything else is answered 401.
"""

from __future__ import annotations

import hmac
import json
from urllib.parse import parse_qsl

from starlette.datastructures import Headers, MutableHeaders
from starlette.types import ASGIApp, Message, Receive, Scope, Send

COOKIE = "twip_token"
TOKEN_ENV = "TWIP_WEB_TOKEN"


def page_csp(
    script: str = "'self'",
    style: str = "'self' 'unsafe-inline'",
    img: str = "'self' data:",
    worker: str | None = None,
) -> str:
    """The pages' Content-Security-Policy; scripts only from files the app serves.

    Nothing comes from another site: /docs and /redoc load their files from the
    app too (web/pages.py), so the API pages work with no network.
    """
    workers = f"worker-src {worker}; " if worker else ""
    return (
        f"default-src 'self'; script-src {script}; style-src {style}; img-src {img}; {workers}"
        "object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
    )


HEADERS = (
    ("Content-Security-Policy", page_csp()),
    ("X-Content-Type-Options", "nosniff"),
    ("X-Frame-Options", "DENY"),
    ("Referrer-Policy", "no-referrer"),
)


def token_problem(token: str) -> str | None:
    """Why `token` cannot be used (it must travel in a header and a cookie), or None."""
    if not token:
        return "must not be empty"
    if not all(c.isascii() and c.isprintable() and c not in ' ";,\\' for c in token):
        return "must be printable ASCII without spaces, quotes, ';', ',' or '\\'"
    return None


def _same(given: str | None, token: bytes) -> bool:
    return given is not None and hmac.compare_digest(given.encode("utf-8", "replace"), token)


def _cookie(headers: Headers) -> str | None:
    for part in headers.get("cookie", "").split(";"):
        name, _, val = part.strip().partition("=")
        if name == COOKIE:
            return val
    return None


class Guard:
    """Security headers on every response; the token check when there is a token."""

    def __init__(self, app: ASGIApp, token: str | None = None) -> None:
        self.app = app
        self.token = token.encode() if token else None

    def _allowed(self, scope: Scope) -> tuple[bool, bool]:
        """(allowed, set the cookie) for this request."""
        assert self.token is not None
        h = Headers(scope=scope)
        scheme, _, cred = h.get("authorization", "").partition(" ")
        if scheme.lower() == "bearer" and _same(cred.strip(), self.token):
            return True, False
        if _same(_cookie(h), self.token):
            return True, False
        query = dict(parse_qsl(scope.get("query_string", b"").decode("latin-1")))
        if _same(query.get("token"), self.token):
            return True, True
        return False, False

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        set_cookie = False
        if self.token is not None:
            ok, set_cookie = self._allowed(scope)
            if not ok:
                await self._refuse(send)
                return
        token = self.token

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                for k, v in HEADERS:
                    if k not in headers:
                        headers[k] = v
                if set_cookie and token is not None:
                    headers.append(
                        "Set-Cookie",
                        f"{COOKIE}={token.decode()}; HttpOnly; SameSite=Strict; Path=/",
                    )
            await send(message)

        await self.app(scope, receive, send_with_headers)

    async def _refuse(self, send: Send) -> None:
        body = json.dumps(
            {
                "detail": "twip-web: this dashboard needs its token (--token or "
                f"{TOKEN_ENV}): send 'Authorization: Bearer TOKEN', or open a page "
                "with ?token=TOKEN"
            }
        ).encode()
        headers = [(k.lower().encode(), v.encode()) for k, v in HEADERS]
        headers += [
            (b"content-type", b"application/json"),
            (b"content-length", str(len(body)).encode()),
            (b"www-authenticate", b'Bearer realm="twip-web"'),
        ]
        await send({"type": "http.response.start", "status": 401, "headers": headers})
        await send({"type": "http.response.body", "body": body})
