"""The simulated robot in real time on a pseudo-terminal, as a real robot's serial port.

The slave side of a pty is the robot's "device" (`/dev/pts/N`, optionally
behind a stable symlink); whatever opens it with pyserial talks TWIP/1 to the
simulated firmware. Bytes leave at the pace of the configured baud rate,
command bytes are read back and obeyed. Optional fault injection (corrupted
frames, noise lines) and a log of every frame sent, for tests.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import queue
import threading
import time
import tty
from pathlib import Path
from typing import IO

import numpy as np

from sim.robot import SimRobot


class PtyEndpoint:
    """A pty pair: the simulator holds the master, the slave path is the robot's port."""

    def __init__(self, symlink: str | Path | None = None) -> None:
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self._slave)
        self.symlink = Path(symlink) if symlink else None
        if self.symlink is not None:
            with contextlib.suppress(FileNotFoundError):
                self.symlink.unlink()
            self.symlink.symlink_to(self.path)

    @property
    def port(self) -> str:
        return str(self.symlink) if self.symlink else self.path

    def close(self) -> None:
        for fd in (self.master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
        if self.symlink is not None:
            with contextlib.suppress(OSError):
                if self.symlink.is_symlink() and os.readlink(self.symlink) == self.path:
                    self.symlink.unlink()


class TcpEndpoint:
    """The robot's link as a TCP server on 127.0.0.1 (`twip-sim serve --tcp PORT`).

    One client at a time (as one Bluetooth host at a time); a new client
    replaces the old. `master` is the connected socket's fd, or -1.
    """

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        import socket

        self._srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._srv.bind((host, port))
        self._srv.listen(1)
        self._srv.settimeout(0.2)
        self.host, self.tcp_port = self._srv.getsockname()[:2]
        self._conn: socket.socket | None = None
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._accept, name="twip-sim-tcp", daemon=True)
        self._thread.start()

    def _accept(self) -> None:

        while not self._closed.is_set():
            try:
                conn, _ = self._srv.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.setblocking(False)
            old, self._conn = self._conn, conn
            if old is not None:
                old.close()

    @property
    def master(self) -> int:
        c = self._conn
        return c.fileno() if c is not None else -1

    @property
    def port(self) -> str:
        return f"socket://{self.host}:{self.tcp_port}"

    def close(self) -> None:
        self._closed.set()
        with contextlib.suppress(OSError):
            self._srv.close()
        if self._conn is not None:
            with contextlib.suppress(OSError):
                self._conn.close()


class LiveSim:
    """Runs a `SimRobot` against the wall clock, writing its bytes to a pty."""

    def __init__(
        self,
        robot: SimRobot,
        endpoint: PtyEndpoint | TcpEndpoint,
        sent_log: IO[str] | None = None,
        corrupt_fraction: float = 0.0,
        noise_fraction: float = 0.0,
        fault_seed: int = 0,
        truth: queue.Queue[dict[str, float]] | None = None,
    ) -> None:
        self.robot = robot
        self.endpoint = endpoint
        self.sent_log = sent_log
        self.corrupt_fraction = corrupt_fraction
        self.noise_fraction = noise_fraction
        self._rng = np.random.default_rng(fault_seed)
        self.truth = truth
        self.stop_event = threading.Event()
        self.bytes_dropped = 0
        self.commands: list[str] = []
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self.epoch_ns = time.time_ns()  # wall time of sim t = 0
        self._reboot = threading.Event()
        self.reboots = 0

    def reboot(self) -> None:
        """Power-cycle the simulated robot: millis() and seq restart, BOOT is sent."""
        self._reboot.set()

    # ------------------------------------------------------------------ faults
    def _maybe_corrupt(self, frame: bytes) -> tuple[bytes, bool]:
        if self.corrupt_fraction <= 0 or self._rng.random() >= self.corrupt_fraction:
            return frame, False
        body_end = frame.rfind(b"*")
        if body_end <= 2:
            return frame, False
        i = int(self._rng.integers(1, body_end))
        old = frame[i]
        new = ord("7") if old != ord("7") else ord("3")
        return frame[:i] + bytes([new]) + frame[i + 1 :], True

    def _log(self, frame: bytes, corrupted: bool, t_s: float) -> None:
        if self.sent_log is not None:
            rec = {
                "t_s": round(t_s, 4),
                "frame": frame.decode("ascii", "replace"),
                "corrupted": corrupted,
            }
            self.sent_log.write(json.dumps(rec) + "\n")
            self.sent_log.flush()

    # ------------------------------------------------------------------ loop
    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        fd = self.endpoint.master
        if fd < 0:  # no client connected: the bytes fall on the floor
            self.bytes_dropped += len(view)
            return
        while view:
            try:
                n = os.write(fd, view)
            except BlockingIOError:
                # nobody is reading and the pty buffer is full: bytes fall on the floor
                self.bytes_dropped += len(view)
                return
            except OSError as e:
                if e.errno in (errno.EIO, errno.EBADF, errno.EPIPE, errno.ECONNRESET):
                    self.bytes_dropped += len(view)
                    return
                raise
            view = view[n:]

    def _read_commands(self) -> None:
        fd = self.endpoint.master
        if fd < 0:
            return
        try:
            data = os.read(fd, 256)
        except (BlockingIOError, OSError):
            return
        for b in data:
            c = chr(b)
            if c.isalpha():
                self.commands.append(c)
                self.robot.command(c)

    def run(self, duration_s: float | None = None) -> None:
        start = time.monotonic()
        self.epoch_ns = time.time_ns()
        try:
            while not self.stop_event.is_set():
                if self._reboot.is_set():
                    self._reboot.clear()
                    from dataclasses import replace

                    self.robot = SimRobot(replace(self.robot.setup, t0_ms=0, script=False))
                    self.reboots += 1
                    start = time.monotonic()
                    self.epoch_ns = time.time_ns()
                elapsed = time.monotonic() - start
                if duration_s is not None and elapsed >= duration_s:
                    break
                self._read_commands()
                self.robot.advance_to(elapsed)
                for em in self.robot.pop_output(elapsed):
                    frame, bad = self._maybe_corrupt(em.data)
                    if self.noise_fraction > 0 and self._rng.random() < self.noise_fraction:
                        self._write(b"~noise\x07\x01~\r\n")
                    self._log(em.data, bad, em.t_s)
                    self._write(frame)
                if self.truth is not None:
                    for tr in self.robot.pop_truth():
                        self.truth.put(tr)
                else:
                    self.robot.truth.clear()
                time.sleep(0.002)
            # bytes already in the robot's receive buffer are still obeyed
            time.sleep(0.05)
            self._read_commands()
        except BaseException as e:  # reported by the owner of the thread
            self.error = e
            raise

    def start(self, duration_s: float | None = None) -> None:
        self._thread = threading.Thread(
            target=self.run, args=(duration_s,), name="twip-sim", daemon=True
        )
        self._thread.start()

    def stop(self) -> None:
        self.stop_event.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
