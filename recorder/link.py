"""The serial link of a live trial, reopened in place after a drop.

Opened with pyserial's `serial_for_url`, so device paths and URLs
(`socket://`, `loop://`, `rfc2217://`) all work. Writes are thread-safe, and
after `seal()` only `S` goes out: once the recorder is stopping, no late CCU
command can follow the stop.
"""

from __future__ import annotations

import contextlib
import threading
from types import TracebackType

import serial

from recorder.errors import LinkError, os_reason


def open_link(port: str, baud: int) -> serial.SerialBase:
    try:
        return serial.serial_for_url(port, baudrate=baud, timeout=0.05, write_timeout=0.5)
    except (serial.SerialException, ValueError, OSError) as e:
        # pyserial's messages repeat the port and the errno; keep the cause
        errno_ = getattr(e, "errno", None)
        reason = os_reason(OSError(errno_, "")) if isinstance(errno_, int) else str(e)
        raise LinkError(f"cannot open port {port}: {reason}") from e


class LinkLost(Exception):
    """The link dropped (device gone, socket closed)."""


class Link:
    """The serial link, reopened in place after a drop; writes are thread-safe.

    After `seal()` only `S` may be written: once the recorder is stopping, no
    late CCU command can follow the stop.
    """

    def __init__(self, port: str, baud: int) -> None:
        self.port = port
        self.baud = baud
        self._lock = threading.Lock()
        self._ser: serial.SerialBase | None = open_link(port, baud)
        self._sealed = False

    @property
    def connected(self) -> bool:
        return self._ser is not None

    def read(self) -> bytes:
        ser = self._ser
        if ser is None:
            raise LinkLost("not connected")
        try:
            n = ser.in_waiting
            return bytes(ser.read(n if n > 0 else 1))
        except (serial.SerialException, OSError, TypeError, ValueError) as e:
            self._drop()
            raise LinkLost(str(e) or type(e).__name__) from e

    def write(self, data: bytes) -> bool:
        with self._lock:
            ser = self._ser
            if ser is None or (self._sealed and data != b"S"):
                return False
            try:
                ser.write(data)
                ser.flush()
                return True
            except (serial.SerialException, OSError, TypeError, ValueError):
                return False

    def seal(self) -> None:
        with self._lock:
            self._sealed = True

    def reopen(self) -> bool:
        try:
            ser = open_link(self.port, self.baud)
        except LinkError:
            return False
        with self._lock:
            self._ser = ser
        return True

    def _drop(self) -> None:
        with self._lock:
            ser, self._ser = self._ser, None
        if ser is not None:
            with contextlib.suppress(Exception):
                ser.close()

    def close(self) -> None:
        self._drop()

    def __enter__(self) -> Link:
        return self

    def __exit__(
        self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
