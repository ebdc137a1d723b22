"""twip's one exception tree.

Every error twip raises on purpose is a `TwipError`; each subclass says which
part failed, and every message names the file, port or URL it is about, so a
script can catch `TwipError` and print `str(e)` as a complete one-line reason.
Causes are chained with `raise ... from`.

    TwipError
    ├── ConfigError        a value the user gave is invalid (an option, a plan, a mission)
    │   └── MissionError   a mission file cannot be used
    ├── LinkError          the serial link could not be opened (port or URL named)
    ├── CameraError        the camera source failed (source named)
    ├── TrialFileError     a trial file cannot be written or read
    │   ├── WriteError     writing failed (disk full, file removed)
    │   ├── ScanError      the bytes are not a readable MCAP file
    │   ├── TrialLoadError the file holds no usable trial
    │   └── RecoverError   an unfinished file cannot be recovered
    ├── TrialAborted       a running trial failed (the robot stopped, the file finished)
    └── PluginError        a registered source or participant is unknown or broken
"""

from __future__ import annotations

import os
from pathlib import Path


class TwipError(Exception):
    """The base of every error twip raises on purpose."""


class ConfigError(TwipError, ValueError):
    """A value the user gave is invalid."""


class MissionError(ConfigError):
    """A mission file cannot be read or is inconsistent."""


class LinkError(TwipError):
    """The serial link could not be opened or was lost."""


class CameraError(TwipError):
    """The camera source could not be opened or failed during the trial."""


class TrialAborted(TwipError):
    """A trial that had started was aborted (the robot was stopped, the file finished)."""


class PluginError(TwipError):
    """A link source, camera source or participant is unknown or failed to load."""


class TrialFileError(TwipError):
    """A trial file cannot be written or read.

    `TrialFileError(reason, path=p)` reads `p: reason`; `.reason` alone is what
    a report puts beside the file name it already shows.
    """

    def __init__(self, reason: str, path: str | Path | None = None) -> None:
        super().__init__(about(path, reason) if path is not None else reason)
        self.reason = reason
        self.path = path


class WriteError(TrialFileError):
    """The trial file cannot be written (full disk, removed file, permissions)."""


class ScanError(TrialFileError):
    """The bytes are not a readable MCAP file."""


class TrialLoadError(TrialFileError):
    """A file that cannot be read as a trial at all."""


class RecoverError(TrialFileError):
    """An unfinished trial file that cannot be recovered."""


def os_reason(e: BaseException) -> str:
    """The short reason of an OS error (`No such file or directory`), else its text."""
    if isinstance(e, OSError):
        if e.strerror:
            return e.strerror
        if isinstance(e.errno, int):
            return os.strerror(e.errno)
    return str(e) or type(e).__name__


def about(path: str | Path, reason: str) -> str:
    """`path: reason`: the one shape of every message about a file."""
    return f"{path}: {reason}"
