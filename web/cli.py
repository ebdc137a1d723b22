"""`twip-web`: the dashboard of a folder of trial files.

Bad options end in one line naming the option and exit 2, before anything is
served. Off loopback (`--host 0.0.0.0`, a LAN address, a host name) it refuses
to start without a token (`--token T` or TWIP_WEB_TOKEN) and warns that it is
serving to the network; with a token, loopback included, every request needs it.
"""

from __future__ import annotations

import argparse
import ipaddress
import os
import socket
import sys
from pathlib import Path
from typing import Any, NoReturn

from web.security import TOKEN_ENV, token_problem


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # exit 2 with one line
        self.exit(2, f"{self.prog}: {message}\n")


def port_number(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 1 <= n <= 65535:
        raise argparse.ArgumentTypeError(f"{n} is not a port number (1..65535)")
    return n


def worker_count(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of processes") from None
    if not 1 <= n <= 256:
        raise argparse.ArgumentTypeError(f"{n} is not a number of processes (1..256)")
    return n


def is_loopback(host: str) -> bool:
    """Whether binding `host` serves this machine only."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False  # a host name, or "" (every address): the network


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = _Parser(
        prog="twip-web",
        description="Browse a folder of trial files: trials, conditions, plots, a JSON API.",
        epilog="example: twip-web trials/   then open http://127.0.0.1:8000/",
    )
    ap.add_argument(
        "folder", nargs="?", type=Path, default=None, help="folder of .mcap files (or --trials)"
    )
    ap.add_argument(
        "--trials", type=Path, default=None, help="folder of .mcap files (default: trials)"
    )
    ap.add_argument(
        "--host", default="127.0.0.1", help="address to bind (127.0.0.1: this machine only)"
    )
    ap.add_argument("--port", type=port_number, default=8000, help="TCP port (1..65535)")
    ap.add_argument(
        "--token",
        default=None,
        help=f"require this token on every request (default: ${TOKEN_ENV}); needed off loopback",
    )
    ap.add_argument(
        "--workers",
        type=worker_count,
        default=None,
        help="processes analysing the trials in the background (default: one per core); "
        "the list answers at once and fills in metrics as they are analysed",
    )
    a = ap.parse_args(argv)
    if a.folder is not None and a.trials is not None and a.folder != a.trials:
        ap.error(f"two folders: {a.folder} and --trials {a.trials}; give one")
    named = "trials folder" if a.folder is not None else "--trials"  # as the user gave it
    a.trials = a.folder or a.trials or Path("trials")
    if a.token is None:
        a.token = os.environ.get(TOKEN_ENV) or None
        origin = TOKEN_ENV
    else:
        origin = "--token"
    if a.token is not None and (why := token_problem(a.token)):
        ap.error(f"{origin}: {why}")
    if not a.trials.exists():
        ap.error(f"{named} {a.trials}: no such folder")
    if not a.trials.is_dir():
        ap.error(f"{named} {a.trials}: not a folder")
    if not is_loopback(a.host) and a.token is None:
        ap.error(
            f"--host {a.host or '(every address)'} serves every trial to the network: "
            f"give a token (--token T or {TOKEN_ENV}=T), or bind 127.0.0.1"
        )
    return a


def _free(host: str, port: int) -> str | None:
    """Why `host:port` cannot be bound, or None."""
    try:
        infos = socket.getaddrinfo(host or None, port, type=socket.SOCK_STREAM)
    except OSError as e:
        return f"--host {host}: {e.strerror or e}"
    family, kind, proto, _, addr = infos[0]
    with socket.socket(family, kind, proto) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(addr)
        except OSError as e:
            return f"--port {port} on {host}: {e.strerror or e}"
    return None


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    why = _free(a.host, a.port)
    if why is not None:
        print(f"twip-web: {why}", file=sys.stderr)
        return 2
    import uvicorn

    from web.app import create_app

    app = create_app(a.trials, token=a.token, workers=a.workers)
    url = f"http://{a.host}:{a.port}/"
    if not is_loopback(a.host):
        print(
            f"twip-web: warning: serving {a.trials.resolve()} to the network on {url}; "
            "every request needs the token",
            file=sys.stderr,
        )
    else:
        print(f"twip-web: {a.trials.resolve()} on {url}", file=sys.stderr)
    # SIGTERM or Ctrl-C: requests still open after this are cut, then the indexer stops
    kw: dict[str, Any] = {
        "host": a.host,
        "port": a.port,
        "log_level": "warning",
        "timeout_graceful_shutdown": 5,
    }
    uvicorn.run(app, **kw)
    return 0


if __name__ == "__main__":
    sys.exit(main())
