"""Foxglove live: `twip-record --foxglove [PORT]` serves the trial as it is recorded.

The trial is served over Foxglove's WebSocket protocol (`foxglove.websocket.v1`)
by the official foxglove-sdk, on 127.0.0.1 (port 8765 by default), with the
topics, schemas and encodings of the trial file itself: what is served is read
back from the file as it grows (recorder/tail.py), in a thread of its own, so
the channels cannot differ from the file's and nothing the recording does ever
waits for it. The SDK keeps a bounded queue per client and drops the oldest
messages of one that does not keep up (a slow or stalled client): the trial
file has everything whatever the clients do. What is served is as old as the
writer's last closed chunk (at most 0.5 s) plus a 50 ms poll.

foxglove-sdk is imported only when `--foxglove` is given.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from recorder.errors import TwipError
from recorder.plugins import TrialContext
from recorder.tail import McapTail

DEFAULT_PORT = 8765
HOST = "127.0.0.1"
POLL_S = 0.05
DRAIN_S = 5.0  # after the trial, how long the thread may take to serve the file's last chunks
FLUSH_S = 0.3  # then how long the clients get to receive the last messages
STOP_S = 2.0  # how long the end of the trial waits for the server to stop


class FoxgloveParticipant:
    """Serves the trial file, as it grows, to Foxglove (or Lichtblick) clients."""

    name = "foxglove"

    def __init__(self, server: Any, context: Any, port: int) -> None:
        self.server, self.context, self.port = server, context, port
        self._channels: dict[int, Any] = {}  # file channel id -> foxglove channel
        self._done = threading.Event()
        self._thread: threading.Thread | None = None
        self.messages = 0
        self.error: str | None = None

    @classmethod
    def for_trial(cls, ctx: TrialContext) -> FoxgloveParticipant | None:
        port = getattr(ctx.options, "foxglove", None)
        if port is None:
            return None
        try:
            import foxglove

            fctx = foxglove.Context()
            server = foxglove.start_server(name="twip-record", host=HOST, port=port, context=fctx)
        except Exception as e:  # a port in use: the trial is recorded without the view
            print(
                f"twip-record: --foxglove {port}: the Foxglove live view cannot start "
                f"({type(e).__name__}: {e}); recording without it",
                file=ctx.log,
                flush=True,
            )
            return None
        p = cls(server, fctx, server.port)
        print(
            f"twip-record: Foxglove live view at ws://{HOST}:{p.port} (open it in Foxglove or "
            "Lichtblick: Open connection, Foxglove WebSocket)",
            file=ctx.log,
            flush=True,
        )
        return p

    # ------------------------------------------------------------------ participant
    def start(self, ctx: TrialContext) -> None:
        if ctx.path is None:
            raise TwipError("the Foxglove live view needs the trial file")
        path = ctx.path
        self._thread = threading.Thread(
            target=self._serve, args=(str(path),), name="twip-foxglove", daemon=True
        )
        self._thread.start()

    def check(self) -> tuple[str, str] | None:
        return None

    def stop(self) -> None:
        """Nothing to stop yet: the thread serves the file until it is finished."""

    def result(self) -> dict[str, Any]:
        return {"port": self.port, "messages": self.messages, "error": self.error}

    def summary(self) -> str | None:
        if self.error is None:
            return None
        return (
            f"twip-record: Foxglove live view stopped early ({self.error}); "
            "the trial file has everything"
        )

    def __enter__(self) -> FoxgloveParticipant:
        return self

    def __exit__(self, *exc: object) -> None:
        """The file is finished (or abandoned): serve its last chunks, then stop the server."""
        self._done.set()
        if self._thread is not None:
            self._thread.join(DRAIN_S)
            time.sleep(FLUSH_S)  # the SDK sends asynchronously: let the last messages leave
        # The SDK's stop closes every client gracefully, which waits (~50 s) on a client that
        # stopped reading: in a daemon thread, so the recorder's end never waits for it long
        stopper = threading.Thread(target=self.server.stop, name="twip-foxglove-stop", daemon=True)
        stopper.start()
        stopper.join(STOP_S)

    # ------------------------------------------------------------------ the thread
    def _serve(self, path: str) -> None:
        try:
            with McapTail(path) as tail:
                while True:
                    done = self._done.is_set()  # read before the poll: nothing is missed
                    msgs = tail.poll()
                    self._advertise(tail)
                    for m in msgs:
                        ch = self._channels.get(m.channel_id)
                        if ch is not None:
                            ch.log(m.data, log_time=m.log_time)
                            self.messages += 1
                    if tail.finished or (done and not tail.behind()):
                        return
                    if not msgs and not tail.behind():
                        self._done.wait(POLL_S)
        except Exception as e:  # the view ends; the recording does not notice
            self.error = f"{type(e).__name__}: {e}"

    def _advertise(self, tail: McapTail) -> None:
        """A Foxglove channel for every channel the file has so far, as the file has it."""
        import foxglove

        for cid, info in tail.channels.items():
            if cid in self._channels:
                continue
            schema = None
            if info.schema_id and info.schema_id in tail.scan.schemas:
                name, enc, data = tail.scan.schemas[info.schema_id]
                schema = foxglove.Schema(name=name, encoding=enc, data=data)
            self._channels[cid] = foxglove.Channel(
                info.topic,
                schema=schema,
                message_encoding=info.message_encoding,
                context=self.context,
                metadata=info.metadata or None,
            )
