"""Decoder throughput on mixed valid and garbage bytes (docs/performance.md: >= 1 MB/s).

Baseline in the same run: the parser a hobby script would write (regex per
line, checksum per frame), so the ratio says what the incremental decoder costs.
"""

from __future__ import annotations

import re
import time
from functools import reduce
from operator import xor

import numpy as np

from recorder.protocol import Decoder, encode_event, encode_telemetry


def make_stream(n_frames: int = 60_000, seed: int = 0) -> bytes:
    rng = np.random.default_rng(seed)
    parts = []
    for i in range(n_frames):
        parts.append(
            encode_telemetry(
                i * 40,
                i % 256,
                float(rng.normal(0, 5)),
                int(rng.integers(-255, 256)),
                int(rng.integers(-255, 256)),
            )
        )
        u = rng.random()
        if u < 0.05:
            parts.append(rng.integers(0, 256, int(rng.integers(1, 80)), dtype=np.uint8).tobytes())
        elif u < 0.08:
            parts.append(encode_event(i * 40, i % 256, "NOTE", "x" * int(rng.integers(0, 40))))
        elif u < 0.10:
            parts.append(b"$T,1,2,3" + b"9" * 200 + b"\r\n")
    return b"".join(parts)


_LINE = re.compile(rb"\$(T),(\d+),(\d+),(-?[\d.]+),(-?\d+),(-?\d+)\*([0-9A-F]{2})\r?")


def naive(data: bytes) -> int:
    n = 0
    for line in data.split(b"\n"):
        m = _LINE.fullmatch(line)
        if m and reduce(xor, line[1 : line.rfind(b"*")], 0) == int(m.group(7), 16):
            n += 1
    return n


def main() -> dict[str, float]:
    data = make_stream()
    mb = len(data) / 1e6
    d = Decoder()
    t0 = time.perf_counter()
    for i in range(0, len(data), 4096):
        d.feed(data[i : i + 4096])
    el = time.perf_counter() - t0
    t1 = time.perf_counter()
    naive(data)
    el_naive = time.perf_counter() - t1
    rate = mb / el
    print(
        f"decoder: {mb:.1f} MB in {el:.2f} s = {rate:.2f} MB/s "
        f"({d.stats.frames_ok} frames, {d.stats.errors} errors); "
        f"naive regex baseline {mb / el_naive:.2f} MB/s; target >= 1 MB/s "
        f"[{'ok' if rate >= 1 else 'MISSED'}]"
    )
    return {"decoder_mb_s": rate, "naive_mb_s": mb / el_naive}


if __name__ == "__main__":
    main()
