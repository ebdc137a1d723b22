"""The simulated overhead camera as MJPEG over HTTP on 127.0.0.1 (`twip-sim serve --camera-port`).

`GET /stream.mjpg` is a multipart/x-mixed-replace stream, which
`cv2.VideoCapture("http://127.0.0.1:P/stream.mjpg")` opens; `GET /frame.jpg`
is one frame. A camera client only watches: in `twip-sim serve` it shows
whichever robot the link has (idle, or the recording's) and does not start the
scenario, which only a recorder opening the link does (docs/simulator.md).
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np

BOUNDARY = b"twipframe"


class MjpegServer:
    def __init__(
        self,
        render: Callable[[], tuple[np.ndarray, bytes]],
        port: int,
        fps: float = 30.0,
        host: str = "127.0.0.1",
    ) -> None:
        self._render = render
        self.fps = fps
        self._jpeg: bytes | None = None
        self._seq = 0
        self._cond = threading.Condition()
        self._stop = threading.Event()
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *_a: object) -> None:
                pass

            def do_GET(self) -> None:
                if self.path.startswith("/frame.jpg"):
                    jpeg, _ = server.wait_frame(-1)
                    self.send_response(200)
                    self.send_header("Content-Type", "image/jpeg")
                    self.send_header("Content-Length", str(len(jpeg)))
                    self.end_headers()
                    self.wfile.write(jpeg)
                    return
                if not self.path.startswith("/stream.mjpg"):
                    self.send_error(404)
                    return
                self.send_response(200)
                self.send_header(
                    "Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY.decode()}"
                )
                self.end_headers()
                seq = -1
                with contextlib.suppress(BrokenPipeError, ConnectionResetError):
                    while not server._stop.is_set():
                        jpeg, seq = server.wait_frame(seq)
                        self.wfile.write(
                            b"--"
                            + BOUNDARY
                            + b"\r\nContent-Type: image/jpeg\r\n"
                            + f"Content-Length: {len(jpeg)}\r\n\r\n".encode()
                            + jpeg
                            + b"\r\n"
                        )

        self.httpd = ThreadingHTTPServer((host, port), Handler)
        self.httpd.daemon_threads = True
        self.port = self.httpd.server_address[1]
        self.url = f"http://{host}:{self.port}/stream.mjpg"
        self._threads = [
            threading.Thread(target=self._produce, daemon=True),
            threading.Thread(target=self.httpd.serve_forever, daemon=True),
        ]
        for t in self._threads:
            t.start()

    def wait_frame(self, after_seq: int) -> tuple[bytes, int]:
        with self._cond:
            while self._jpeg is None or self._seq <= after_seq:
                self._cond.wait(0.5)
                if self._stop.is_set() and self._jpeg is not None:
                    break
            assert self._jpeg is not None
            return self._jpeg, self._seq

    def _produce(self) -> None:
        t0 = time.monotonic()
        i = 0
        while not self._stop.is_set():
            wait = t0 + i / self.fps - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            _, jpeg = self._render()
            with self._cond:
                self._jpeg = jpeg
                self._seq += 1
                self._cond.notify_all()
            i += 1

    def close(self) -> None:
        self._stop.set()
        self.httpd.shutdown()
        self.httpd.server_close()
