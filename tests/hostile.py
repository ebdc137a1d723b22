"""Hostile trial files, built from real ones: what a crash, a bad disk or an attacker leaves.

`make_hostile(folder, good)` writes every kind into `folder` and returns
{file name: what it is}. Used by tests/test_hostile_suite.py and
benchmarks/bench_hostile.py. Built with `struct` at the level of MCAP records
(the MCAP specification's layouts, little-endian), so nothing here trusts the
code under test.
"""

from __future__ import annotations

import os
import random
import struct
import subprocess
import sys
from pathlib import Path

import zstandard

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_DATA_END = 0x0F


def _s(v: str) -> bytes:
    b = v.encode()
    return struct.pack("<I", len(b)) + b


def _rec(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def records(data: bytes) -> list[tuple[int, int, int]]:
    """(opcode, offset, total length) of each top-level record of a well-formed file."""
    out = []
    off = len(MAGIC)
    while off + 9 <= len(data):
        op, n = struct.unpack_from("<BQ", data, off)
        if off + 9 + n > len(data):
            break
        out.append((op, off, 9 + n))
        off += 9 + n
        if op == OP_FOOTER:
            break
    return out


def chunks(data: bytes) -> list[tuple[int, int]]:
    return [(off, n) for op, off, n in records(data) if op == OP_CHUNK]


def _header() -> bytes:
    return _rec(OP_HEADER, _s("") + _s("hostile"))


def _json_channel_records(topic: str = "/robot/telemetry") -> bytes:
    schema = _rec(
        OP_SCHEMA,
        struct.pack("<H", 1)
        + _s("twip.Telemetry")
        + _s("jsonschema")
        + struct.pack("<I", 2)
        + b"{}",
    )
    chan = _rec(
        OP_CHANNEL, struct.pack("<HH", 1, 1) + _s(topic) + _s("json") + struct.pack("<I", 0)
    )
    return schema + chan


def _message(seq: int, t_ns: int, data: bytes) -> bytes:
    return _rec(OP_MESSAGE, struct.pack("<HIQQ", 1, seq, t_ns, t_ns) + data)


def _footer() -> bytes:
    return _rec(OP_DATA_END, struct.pack("<I", 0)) + _rec(OP_FOOTER, struct.pack("<QQI", 0, 0, 0))


def _chunk(
    inner: bytes, compressed: bytes, usize: int | None = None, n: int | None = None
) -> bytes:
    size = len(inner) if usize is None else usize
    body = struct.pack("<QQQI", 0, 0, size, 0) + _s("zstd")
    body += struct.pack("<Q", len(compressed) if n is None else n) + compressed
    return _rec(OP_CHUNK, body)


def telemetry_file(payloads: list[bytes]) -> bytes:
    """A finished file of one telemetry channel with these raw JSON payloads (no chunking)."""
    t0 = 1_767_225_600 * 10**9
    msgs = b"".join(_message(i, t0 + i * 40_000_000, p) for i, p in enumerate(payloads))
    return MAGIC + _header() + _json_channel_records() + msgs + _footer() + MAGIC


def _tel(i: int, pitch: str = "1.5", pwm: str = "10", extra: str = "") -> bytes:
    return (
        f'{{"t_robot_ms":{1000 + 40 * i},"seq":{i % 256},"pitch_deg":{pitch},'
        f'"pwm_left":{pwm},"pwm_right":{pwm}{extra}}}'
    ).encode()


_BOMB_CACHE: dict[int, bytes] = {}


def _zeros_zstd(size: int) -> bytes:
    if size not in _BOMB_CACHE:
        c = zstandard.ZstdCompressor(level=3)
        w = c.compressobj()
        block = bytes(1 << 24)
        out = [w.compress(block) for _ in range(size >> 24)]
        out.append(w.flush())
        _BOMB_CACHE[size] = b"".join(out)
    return _BOMB_CACHE[size]


def make_hostile(folder: Path, good: Path, seed: int = 1) -> dict[str, str]:
    """Write the hostile files into `folder`; returns {name: description}."""
    folder.mkdir(parents=True, exist_ok=True)
    data = good.read_bytes()
    rng = random.Random(seed)
    made: dict[str, str] = {}

    def put(name: str, what: str, content: bytes) -> None:
        (folder / name).write_bytes(content)
        made[name] = what

    cks = chunks(data)
    assert len(cks) >= 3, "the good file needs at least three chunks"
    mid_off, mid_len = cks[len(cks) // 2]
    for k in range(6):
        pos = rng.randrange(len(MAGIC), len(data))
        b = bytearray(data)
        b[pos] ^= 1 << rng.randrange(8)
        put(f"flip{k}.mcap", f"one bit flipped at byte {pos}", bytes(b))
    b = bytearray(data)
    b[mid_off + 40 : mid_off + 40 + min(400, mid_len - 60)] = bytes(min(400, mid_len - 60))
    put("zeroed_chunk.mcap", "400 bytes zeroed inside the middle chunk", bytes(b))
    b = bytearray(data)
    b[mid_off + mid_len // 2] ^= 0xFF
    put("flip_middle_chunk.mcap", "one byte flipped in the middle chunk", bytes(b))
    for frac in (0.0005, 0.01, 0.3, 0.75, 0.999):
        put(
            f"cut{int(frac * 1000)}.mcap", f"truncated at {frac:.1%}", data[: int(len(data) * frac)]
        )
    dup = data[: mid_off + mid_len] + data[mid_off : mid_off + mid_len] + data[mid_off + mid_len :]
    put("dup_chunk.mcap", "the middle chunk written twice", dup)
    # zip bombs: a complete chunk of 1 GiB of zeros, a torn one declaring 2 GiB
    pre = MAGIC + _header() + _json_channel_records()
    z1 = _zeros_zstd(1 << 30)
    put(
        "bomb_1gib.mcap",
        "complete chunk of 1 GiB of zeros",
        pre + _chunk(b"", z1, 1 << 30) + _footer() + MAGIC,
    )
    z2 = _zeros_zstd(2 << 30)
    put(
        "bomb_2gib_torn.mcap",
        "torn chunk of 2 GiB of zeros",
        pre + _chunk(b"", z2[: 64 * 1024], 2 << 30, len(z2) + 10**6),
    )
    put(
        "huge_length.mcap",
        "a record declaring 2^62 bytes",
        pre + struct.pack("<BQ", OP_MESSAGE, 1 << 62) + b"x" * 100,
    )
    put(
        "huge_usize.mcap",
        "a chunk declaring 2^60 uncompressed bytes",
        pre + _chunk(b"", zstandard.compress(b"\0" * 100), 1 << 60) + _footer() + MAGIC,
    )
    n = 300
    put("nan.mcap", "pitch NaN", telemetry_file([_tel(i, "NaN") for i in range(n)]))
    put("inf.mcap", "pitch Infinity", telemetry_file([_tel(i, "Infinity") for i in range(n)]))
    put("e308.mcap", "pitch 1e308", telemetry_file([_tel(i, "1e308") for i in range(n)]))
    put(
        "mixed_nan.mcap",
        "every other pitch NaN",
        telemetry_file([_tel(i, "NaN" if i % 2 else "2.0") for i in range(n)]),
    )
    put(
        "wrong_types.mcap",
        "pitch a string, pwm a list",
        telemetry_file([_tel(i, '"x"', "[1]") for i in range(n)]),
    )
    put(
        "bad_json.mcap",
        "payloads that are not JSON",
        telemetry_file([b"{not json" if i % 3 else _tel(i) for i in range(n)]),
    )
    put(
        "not_object.mcap",
        "payloads that are JSON but not objects",
        telemetry_file([b"[1,2,3]" for _ in range(n)]),
    )
    put(
        "missing_fields.mcap",
        "telemetry without pitch",
        telemetry_file([b'{"t_robot_ms":%d,"seq":1}' % i for i in range(n)]),
    )
    put("empty.mcap", "an empty file", b"")
    put("magic_only.mcap", "magic and nothing else", MAGIC)
    put("garbage.mcap", "random bytes", bytes(rng.randrange(256) for _ in range(5000)))
    os.mkfifo(folder / "fifo.mcap")
    made["fifo.mcap"] = "a FIFO"
    (folder / "dir.mcap").mkdir()
    made["dir.mcap"] = "a directory named like a trial"
    (folder / "loop").mkdir()
    os.symlink(folder / "loop", folder / "loop" / "again")
    os.symlink(folder / "self.mcap", folder / "self.mcap")
    made["self.mcap"] = "a symlink to itself"
    return made


# runs twip-report's main() and writes its own peak RSS (and its workers') to a file
_MEASURED = (
    "import resource, sys\n"
    "from analysis.cli import main\n"
    "try:\n"
    "    rc = main(sys.argv[2:])\n"
    "finally:\n"
    "    self, kids = (resource.getrusage(w).ru_maxrss\n"
    "                  for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))\n"
    "    open(sys.argv[1], 'w').write(f'{max(self, kids)} {self} {kids}')\n"
    "sys.exit(rc)\n"
)


def report_measured(
    args: list[str], rss_file: Path, timeout: float, env: dict[str, str] | None = None
) -> tuple[subprocess.CompletedProcess[str], float]:
    """twip-report in a child of its own; its result and its peak RSS in MB."""
    r = subprocess.run(
        [sys.executable, "-c", _MEASURED, str(rss_file), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        cwd=Path(__file__).resolve().parents[1],
    )
    return r, int(rss_file.read_text().split()[0]) / 1024
