"""A trial's topics as columns, and their DataFrames built once, on first access.

`Frames` is the `Trial.topics` mapping that `load_trial` returns. The topics the
metrics read (`EAGER`) are read, decoded and checked at load time, so their damage
is in the trial's warnings at once; the others (the simulator's ground truth, the
planner's targets, robot text lines, unknown topics) are read from the file and
decoded on first access (all of them at once), and a warning about their damage
joins the trial's warnings then. Each topic's
DataFrame is built in one go, on first access, with `t_s` on robot time
(docs/file-format.md, "Time"); `column(topic, name)` hands a column over as a
numpy array without building the DataFrame at all.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from analysis.columns import NAN, Columns, decode
from recorder import contract
from recorder.robot_time import robot_seconds, signed_step_ms

if TYPE_CHECKING:
    import pandas as pd

# The topics `analyse` reads: decoded (and their damage counted) at load time.
EAGER = frozenset(
    t.name
    for t in (
        contract.TELEMETRY,
        contract.TRIAL_EVENT,
        contract.ROBOT_EVENT,
        contract.LINK_STATS,
        contract.CLOCK_SYNC,
        contract.COMMAND,
        contract.COMMAND_ACK,
        contract.POSE,
        contract.MARKERS,
    )
)
_Raw = tuple[list[bytes], list[int], list[int]]  # payloads, log times, publish times
_Tel = tuple[np.ndarray, np.ndarray, np.ndarray]  # publish ns, robot ms, robot s


def _anchor_robot_ms(
    ev_ms: np.ndarray,
    ev_pub: np.ndarray,
    tel_pub: np.ndarray,
    tel_ms: np.ndarray,
    tel_t: np.ndarray,
) -> np.ndarray:
    """Robot seconds of records with t_robot_ms, from the nearest telemetry sample."""
    i = np.clip(np.searchsorted(tel_pub, ev_pub), 0, len(tel_pub) - 1)
    j = np.clip(i - 1, 0, len(tel_pub) - 1)
    near = np.where(np.abs(tel_pub[j] - ev_pub) < np.abs(tel_pub[i] - ev_pub), j, i)
    return tel_t[near] + signed_step_ms(tel_ms[near], ev_ms) / 1000.0


def _by_publish(pub: np.ndarray, tel_pub: np.ndarray, tel_t: np.ndarray) -> np.ndarray:
    """Robot seconds of host-timed records, by the telemetry's publish-to-robot relation."""
    if len(tel_pub) == 1:
        return np.asarray(tel_t[0] + (pub - tel_pub[0]) / 1e9, dtype=float)
    t = np.interp(pub, tel_pub, tel_t)
    lo = pub < tel_pub[0]
    hi = pub > tel_pub[-1]
    t[lo] = tel_t[0] + (pub[lo] - tel_pub[0]) / 1e9
    t[hi] = tel_t[-1] + (pub[hi] - tel_pub[-1]) / 1e9
    return np.asarray(t, dtype=float)


class _Topic:
    """One topic decoded to columns (and its robot seconds, once computed)."""

    def __init__(self, cols: Columns, log: np.ndarray, pub: np.ndarray) -> None:
        self.cols, self.log, self.pub = cols, log, pub
        self.t: np.ndarray | None = None


class Frames(Mapping[str, "pd.DataFrame"]):
    """The topics of a trial, in channel order (module docstring)."""

    def __init__(
        self, warnings: list[str], fetch: Callable[[set[str]], dict[str, list[_Raw]]] | None = None
    ) -> None:
        self.warnings = warnings  # the trial's: undecodable messages are counted here
        self._fetch = fetch  # reads the messages of topics added `later`, when first asked for
        self._later: set[str] = set()
        self._order: dict[str, None] = {}
        self._topics: dict[str, _Topic] = {}
        self._raw: dict[str, list[_Raw]] = {}  # not decoded yet
        self._frames: dict[str, pd.DataFrame] = {}
        self._tel: _Tel | None = None

    def add(
        self, topic: str, datas: list[bytes], log: list[int], pub: list[int], now: bool
    ) -> None:
        """A channel's messages: decoded now, or kept for the topic's first access."""
        self._order.setdefault(topic, None)
        if now:
            self._decode(topic, (datas, log, pub))
        else:
            self._raw.setdefault(topic, []).append((datas, log, pub))

    def _decode(self, topic: str, raw: _Raw) -> None:
        datas, log_l, pub_l = raw
        cols, keep = decode(topic, datas)
        if len(keep) < len(datas):
            name = "telemetry" if topic == contract.TELEMETRY.name else topic
            self.warnings.append(f"{len(datas) - len(keep)} {name} messages undecodable, skipped")
        if not keep:
            return
        log = np.asarray(log_l, dtype=np.int64)
        pub = np.asarray(pub_l, dtype=np.int64)
        if len(keep) < len(datas):
            idx = np.asarray(keep, dtype=np.int64)
            log, pub = log[idx], pub[idx]
        self._topics[topic] = _Topic(cols, log, pub)  # a later channel of the topic wins

    def later(self, topic: str) -> None:
        """A topic in the file, read (with the others added so) on first access."""
        self._order.setdefault(topic, None)
        self._later.add(topic)

    def _topic(self, topic: str) -> _Topic | None:
        if topic in self._later and self._fetch is not None:
            later, self._later = self._later, set()
            for t, raws in self._fetch(later).items():
                self._raw.setdefault(t, []).extend(raws)
        for raw in self._raw.pop(topic, ()):
            self._decode(topic, raw)
        return self._topics.get(topic)

    def _all(self) -> list[str]:
        for topic in list(self._order):
            self._topic(topic)
        return [t for t in self._order if t in self._topics]

    def __getitem__(self, topic: str) -> pd.DataFrame:
        df = self._frames.get(topic)
        if df is None:
            if self._topic(topic) is None:
                raise KeyError(topic)
            df = self._frames[topic] = self._build(topic)
        return df

    def __iter__(self) -> Iterator[str]:
        return iter(self._all())

    def __len__(self) -> int:
        return len(self._all())

    def __contains__(self, topic: object) -> bool:
        return isinstance(topic, str) and self._topic(topic) is not None

    def telemetry_time(self) -> _Tel | None:
        """The telemetry's publish times, robot ms and robot seconds, sorted by publish time."""
        tel = self._topic(contract.TELEMETRY.name)
        if tel is None:
            return None
        if self._tel is None:
            order = np.argsort(tel.pub, kind="stable")
            if (np.diff(order) != 1).any():  # out of order: sort every column
                o = order.tolist()
                tel.cols = {k: [c[i] for i in o] for k, c in tel.cols.items()}
                tel.log, tel.pub = tel.log[order], tel.pub[order]
            ms = np.asarray(tel.cols["t_robot_ms"]).astype(np.int64)
            self._tel = (tel.pub, ms, robot_seconds(ms, tel.pub))
        return self._tel

    def robot_t(self, topic: str) -> np.ndarray | None:
        """The topic's `t_s` (None without telemetry)."""
        tt = self.telemetry_time()
        d = self._topic(topic)
        if tt is None or d is None:
            return None
        if topic == contract.TELEMETRY.name:
            return tt[2]
        if d.t is None:
            d.t = _robot_t(d, tt)
        return d.t

    def column(self, topic: str, col: str, dtype: Any = None) -> np.ndarray | None:
        """One column as an array (object dtype unless `dtype`), without building the
        topic's DataFrame; None when the topic or the column is absent."""
        df = self._frames.get(topic)
        if df is not None:
            return None if col not in df.columns else df[col].to_numpy(dtype=dtype)
        self.telemetry_time()  # telemetry sorted first
        d = self._topic(topic)
        if d is None:
            return None
        if col in ("t_s", "log_time_ns", "publish_time_ns"):
            v = {"t_s": self.robot_t(topic), "log_time_ns": d.log, "publish_time_ns": d.pub}[col]
            return None if v is None else v if dtype is None else v.astype(dtype)
        c = d.cols.get(col)
        return None if c is None else np.asarray(c, dtype=dtype if dtype is not None else object)

    def _build(self, topic: str) -> pd.DataFrame:
        self.telemetry_time()  # telemetry sorted first
        d = self._topics[topic]
        cols: dict[str, Any] = dict(d.cols)
        cols["log_time_ns"] = d.log
        cols["publish_time_ns"] = d.pub
        t = self.robot_t(topic)
        if t is not None:
            cols["t_s"] = t
        import pandas as pd  # here, not at import: the metrics need no DataFrame

        return pd.DataFrame(cols)


def _robot_t(d: _Topic, tt: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
    """Robot seconds of a topic's records: by t_robot_ms where they carry it, else by
    their publish time (module docstring)."""
    tel_pub, tel_ms, tel_t = tt
    pub = d.pub
    t = _by_publish(pub.astype(np.float64), tel_pub.astype(np.float64), tel_t)
    col = d.cols.get("t_robot_ms")
    if col is None:
        return t
    if None not in col and NAN not in col:  # every record has it (NAN: a key missing)
        has = np.ones(len(col), dtype=bool)
        ms = np.asarray(col, dtype=np.int64)
    else:  # where it is not null (as pandas' notna sees a number column)
        has = np.array([v is not None and v == v for v in col], dtype=bool)
        ms = np.asarray([v for v, h in zip(col, has, strict=True) if h]).astype(np.int64)
    if has.any():
        t[has] = _anchor_robot_ms(ms, pub[has], tel_pub, tel_ms, tel_t)
    return t
