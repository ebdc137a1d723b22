"""The simulated robot in real time on a pseudo-terminal, as a real robot's serial port.

The slave side of a pty is the robot's "device" (`/dev/pts/N`, optionally
behind a stable symlink); whatever opens it with pyserial talks TWIP/1 to the
simulated firmware. Bytes leave at the pace of the configured baud rate,
command bytes are read back and obeyed. Optional fault injection (corrupted
frames, noise lines) and a log of every frame sent, for tests.

With `arm_on_attach` (`twip-sim serve`) the robot balances idle until a
recorder opens the link, then a fresh robot runs the scenario from the start
for that recorder, and the simulator re-arms when it goes away. How it knows:
on the pty, `poll()` on the master reports `POLLHUP` while no process holds
the slave open (the simulator closes its own slave fd for this); on TCP, the
accepted connection (a new one replaces the old and starts the scenario again)
and its end of file or a failed write.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import queue
import select
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import IO

import numpy as np

from sim import kernel as K
from sim.robot import SimRobot, TrialSetup


def warm_up_kernel() -> float:
    """Compile the 1 kHz kernel (or load it from numba's cache) now; returns the seconds taken.

    Called before the first telemetry frame can be sent (`twip-sim serve`
    before it announces its port, `--port sim` before the recorder starts), so
    no trial contains a compile stall. The argument types are those
    `SimRobot` calls it with; `n = 0` runs no step.
    """
    t0 = time.perf_counter()
    z = np.zeros(1)
    K.run(np.zeros(K.N_STATE), np.zeros(K.N_PARAMS), z, z.copy(), np.zeros((1, K.NOISE_COLS)), 0)
    return time.perf_counter() - t0


class PtyEndpoint:
    """A pty pair: the simulator holds the master, the slave path is the robot's port.

    `hold_slave=False` closes the simulator's own slave fd, so that `attached()`
    can tell from the master whether any process has the port open (Linux
    reports `POLLHUP` on the master while none has).
    """

    generation = 0  # a pty cannot tell one opener from the next

    def __init__(self, symlink: str | Path | None = None, hold_slave: bool = True) -> None:
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self._slave)
        if not hold_slave:
            os.close(self._slave)
            self._slave = -1
        self._poll = select.poll()
        self._poll.register(self.master, select.POLLIN | select.POLLHUP)
        self.symlink = Path(symlink) if symlink else None
        if self.symlink is not None:
            with contextlib.suppress(FileNotFoundError):
                self.symlink.unlink()
            self.symlink.symlink_to(self.path)

    @property
    def port(self) -> str:
        return str(self.symlink) if self.symlink else self.path

    def attached(self) -> bool:
        """Whether a process (other than the simulator itself) has the slave open."""
        if self._slave >= 0:
            return True
        return not any(ev & select.POLLHUP for _fd, ev in self._poll.poll(0))

    def drop(self, fd: int) -> None:
        """A failed read or write on the master: nothing to do, `attached()` sees the hang-up."""

    def close(self) -> None:
        for fd in (self.master, self._slave):
            if fd < 0:
                continue
            with contextlib.suppress(OSError):
                os.close(fd)
        if self.symlink is not None:
            with contextlib.suppress(OSError):
                if self.symlink.is_symlink() and os.readlink(self.symlink) == self.path:
                    self.symlink.unlink()


class TcpEndpoint:
    """The robot's link as a TCP server on 127.0.0.1 (`twip-sim serve --tcp PORT`).

    One client at a time (as one Bluetooth host at a time); a new client
    replaces the old. `master` is the connected socket's fd, or -1;
    `generation` counts the accepted clients.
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
        self._lock = threading.Lock()
        self.generation = 0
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
            with self._lock:
                old, self._conn = self._conn, conn
                self.generation += 1
            if old is not None:
                old.close()

    @property
    def master(self) -> int:
        c = self._conn
        return c.fileno() if c is not None else -1

    def attached(self) -> bool:
        return self._conn is not None

    def drop(self, fd: int) -> None:
        """The client at `fd` closed its end (end of file, reset, broken pipe): forget it."""
        with self._lock:
            c = self._conn
            if c is None or c.fileno() != fd:
                return  # already replaced by a newer client
            self._conn = None
        with contextlib.suppress(OSError):
            c.close()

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
    """Runs a `SimRobot` against the wall clock, writing its bytes to a pty or a socket.

    `arm_on_attach=False` (the in-process `--port sim`): `robot` runs its
    scenario from `start()`. `arm_on_attach=True` (`twip-sim serve`): an idle
    copy of the robot (same setup, no operator script) balances with its
    output discarded until `endpoint.attached()`; then `robot`, or a fresh one
    built from the same setup, runs the scenario from t = 0, its `millis()`
    restarting at `t0_ms` with a `BOOT` event (as an Arduino resets when the
    host opens its serial port). When the recorder goes away the robot is
    replaced by a new idle one and the next recorder gets the scenario again.
    `announce` receives one line per attach and detach.
    """

    def __init__(
        self,
        robot: SimRobot,
        endpoint: PtyEndpoint | TcpEndpoint,
        sent_log: IO[str] | None = None,
        corrupt_fraction: float = 0.0,
        noise_fraction: float = 0.0,
        fault_seed: int = 0,
        truth: queue.Queue[dict[str, float]] | None = None,
        arm_on_attach: bool = False,
        announce: Callable[[str], None] | None = None,
        make_robot: Callable[[TrialSetup], SimRobot] = SimRobot,
    ) -> None:
        self.setup = robot.setup
        self.make_robot = make_robot  # each new robot (re-arm, reboot): its own firmware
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
        self.arm_on_attach = arm_on_attach
        self.announce = announce or (lambda _line: None)
        self.armed = not arm_on_attach  # the robot's output goes to the link
        self.recordings = 0  # recorders that attached (arm_on_attach)
        self.last_recording_s: float | None = None  # robot t when the last recorder left
        self._generation = -1
        self._next: SimRobot | None = None
        if arm_on_attach:
            self._next, self.robot = robot, self._idle_robot()

    def _idle_robot(self) -> SimRobot:
        return self.make_robot(replace(self.setup, script=False))

    def _replace(self, new: SimRobot) -> None:
        old, self.robot = self.robot, new
        if old is not new:
            old.close()

    def reboot(self) -> None:
        """Power-cycle the simulated robot: millis() and seq restart, BOOT is sent."""
        self._reboot.set()

    def _follow_link(self, start: float) -> float:
        """Arm on a new recorder, re-arm when it leaves; returns the robot's t = 0 (monotonic)."""
        attached = self.endpoint.attached()
        gen = self.endpoint.generation
        if attached and (not self.armed or gen != self._generation):
            if self.armed:
                self.announce(f"recorder replaced at t = {self.robot.t_s:.1f} s")
            self._generation = gen
            self._replace(self._next or self.make_robot(self.setup))
            self._next = None
            self.armed = True
            self.recordings += 1
            self.epoch_ns = time.time_ns()
            what = "starts" if self.setup.script else "starts (no script: the link drives)"
            self.announce(f"recorder attached, {self.setup.scenario} {what}")
            return time.monotonic()
        if not attached and self.armed:
            # what the recorder sent before it closed (its final S) is still obeyed
            for _ in range(64):
                if not self._read_commands():
                    break
            self.robot.advance_to(time.monotonic() - start)
            self.last_recording_s = self.robot.t_s
            self.announce(
                f"recorder detached at t = {self.robot.t_s:.1f} s; "
                "idle until the next recorder attaches"
            )
            self.armed = False
            self._replace(self._idle_robot())
            if self._next is None:
                self._next = self.make_robot(self.setup)
            return time.monotonic()
        return start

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
                    self.endpoint.drop(fd)
                    return
                raise
            view = view[n:]

    def _read_commands(self) -> bool:
        """Obey the command bytes waiting on the link; False when there were none."""
        fd = self.endpoint.master
        if fd < 0:
            return False
        try:
            data = os.read(fd, 256)
        except BlockingIOError:
            return False
        except OSError:
            self.endpoint.drop(fd)
            return False
        if not data:  # end of file: the TCP client closed its end
            self.endpoint.drop(fd)
            return False
        for b in data:
            c = chr(b)
            if c.isalpha():
                self.commands.append(c)
                self.robot.command(c)
        return True

    def _step(self, elapsed: float) -> None:
        if self.armed:
            self._read_commands()
        self.robot.advance_to(elapsed)
        for em in self.robot.pop_output(elapsed):
            if not self.armed:
                continue  # the idle robot's output reaches nobody
            frame, bad = self._maybe_corrupt(em.data)
            if self.noise_fraction > 0 and self._rng.random() < self.noise_fraction:
                self._write(b"~noise\x07\x01~\r\n")
            self._log(em.data, bad, em.t_s)
            self._write(frame)
        if self.truth is not None and self.armed:
            for tr in self.robot.pop_truth():
                self.truth.put(tr)
        else:
            self.robot.truth.clear()

    def run(self, duration_s: float | None = None) -> None:
        begin = start = time.monotonic()
        self.epoch_ns = time.time_ns()
        try:
            while not self.stop_event.is_set():
                if duration_s is not None and time.monotonic() - begin >= duration_s:
                    break
                if self.arm_on_attach:
                    start = self._follow_link(start)
                if self._reboot.is_set():
                    self._reboot.clear()
                    self._replace(self.make_robot(replace(self.setup, t0_ms=0, script=False)))
                    self.reboots += 1
                    start = time.monotonic()
                    self.epoch_ns = time.time_ns()
                self._step(time.monotonic() - start)
                time.sleep(0.002)
            # bytes already in the robot's receive buffer are still obeyed
            time.sleep(0.05)
            if self.armed:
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
        self.close_robots()

    def close_robots(self) -> None:
        for r in (self.robot, self._next):
            if r is not None:
                r.close()
