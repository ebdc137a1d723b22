"""Write the shared TWIP/1 test vectors (firmware/test/vectors.tsv) from the Python encoder.

    python firmware/test/make_vectors.py

Both sides are held to the file: tests/test_firmware.py decodes every frame
with the Python decoder and re-encodes it with the Python encoder, and the
host-compiled C test (firmware/test/test_twip_link.c) encodes every frame
with the firmware library and compares byte for byte. Columns are tab-separated;
`frame` is the line without its "\\r\\n".
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from recorder.protocol import checksum, encode_ack, encode_event, encode_telemetry

OUT = Path(__file__).resolve().parent / "vectors.tsv"


def rows() -> list[list[str]]:
    out: list[list[str]] = []
    seq = 0
    tel = [
        (0, 0, 0, 0),
        (1000, -125, -120, 118),
        (40, 5, 255, -255),
        (2**32 - 1, -4500, 0, 0),
        (123456789, 1, -1, 1),
        (86400000, -1, 7, -7),
        (999, 18000, 100, 99),
        (5, -18000, -255, 255),
    ]
    for t, p, left, right in tel:
        f = encode_telemetry(t, seq, p / 100, left, right).rstrip(b"\r\n").decode()
        out.append(["T", str(t), str(seq), str(p), str(left), str(right), "", "", "", f])
        seq = (seq + 1) % 256
    for t, p, left, right, rate, el, er in [
        (2000, 250, 30, 31, -15, 1400, -1400),
        (3000, -3, 0, 0, 12345, 0, 2147483647),
        (4000, 0, -5, 5, -1, -2147483648, 7),
    ]:
        f = encode_telemetry(t, seq, p / 100, left, right, rate / 10, el, er)
        out.append(
            [
                "TX",
                str(t),
                str(seq),
                str(p),
                str(left),
                str(right),
                str(rate),
                str(el),
                str(er),
                f.rstrip(b"\r\n").decode(),
            ]
        )
        seq = (seq + 1) % 256
    for t, code, text in [
        (10, "BOOT", "twip robot v1"),
        (4000, "LIFT", "payload 20 g"),
        (4100, "GRIP", ""),
        (7000, "TIP", "pitch past 45 deg, motors cut"),
        (9000, "LOWBAT", "6.1 V"),
        (9500, "X_1", "a, b, c"),
    ]:
        f = encode_event(t, seq, code, text).rstrip(b"\r\n").decode()
        out.append(["E", str(t), str(seq), code, text, "", "", "", "", f])
        seq = (seq + 1) % 256
    for t, c in [(5000, "F"), (5001, "S"), (5002, "U")]:
        f = encode_ack(t, seq, c).rstrip(b"\r\n").decode()
        out.append(["A", str(t), str(seq), c, "", "", "", "", "", f])
        seq = (seq + 1) % 256
    # seq wraps from 255 to 0
    for s in (254, 255, 0):
        f = encode_telemetry(6000 + s, s, 1.0, 2, 3).rstrip(b"\r\n").decode()
        out.append(["T", str(6000 + s), str(s), "100", "2", "3", "", "", "", f])
    # frames the decoder must reject (Python side only): the counter that goes up
    bad_body = "T,1,0,1.00,0,0"
    wrong = checksum(bad_body.encode()) ^ 0x5A
    out.append(["BAD", "bad_checksum", "", "", "", "", "", "", "", f"${bad_body}*{wrong:02X}"])
    body = "T,1,0,abc,0,0"  # right checksum, field that is not a number
    out.append(
        ["BAD", "malformed", "", "", "", "", "", "", "", f"${body}*{checksum(body.encode()):02X}"]
    )
    out.append(["BAD", "malformed", "", "", "", "", "", "", "", "$T,1,0,1.00,300,0"])
    out.append(["BAD", "overlong", "", "", "", "", "", "", "", "$E,1,0,NOTE," + "x" * 130])
    return out


if __name__ == "__main__":
    header = "# kind\tt_ms\tseq\ta\tb\tc\td\te\tf\tframe\n"
    OUT.write_text(header + "".join("\t".join(r) + "\n" for r in rows()))
    print(f"wrote {OUT}")
