"""`twip-web`: the dashboard of a folder of trial files."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="twip-web",
        description="Browse a folder of trial files: trials, conditions, plots, a JSON API.",
        epilog="example: twip-web --trials trials/   then open http://127.0.0.1:8000/",
    )
    ap.add_argument("--trials", type=Path, default=Path("trials"), help="folder of .mcap files")
    ap.add_argument(
        "--host", default="127.0.0.1", help="address to bind (127.0.0.1: this machine only)"
    )
    ap.add_argument("--port", type=int, default=8000)
    a = ap.parse_args(argv)
    if not a.trials.is_dir():
        print(f"twip-web: trials folder {a.trials} does not exist", file=sys.stderr)
        return 2
    import uvicorn

    from web.app import create_app

    app = create_app(a.trials)
    print(f"twip-web: {a.trials.resolve()} on http://{a.host}:{a.port}/", file=sys.stderr)
    uvicorn.run(app, host=a.host, port=a.port, log_level="warning")
    return 0


if __name__ == "__main__":
    sys.exit(main())
