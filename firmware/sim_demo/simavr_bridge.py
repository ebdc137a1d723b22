"""Run compiled AVR firmware under simavr with its UART on a pseudo-terminal.

    python firmware/sim_demo/simavr_bridge.py firmware/build/uart_demo.elf
    twip-record --port /dev/pts/N          # the path it prints

Debian's `simavr` prints what the firmware writes to UART0 on its console, a
line at a time, with non-printable bytes shown as '.', so a TWIP/1 frame's
"\\r\\n" arrives as "..". TWIP/1 lines are printable ASCII, so the bridge maps
a line ending in ".." back to the bytes "\\r\\n" and writes the line to the
pty. One direction only: simavr's console does not feed bytes back into the
UART, so commands from the host are not delivered (docs/hardware.md).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tty

ANSI = re.compile(rb"\x1b\[[0-9;]*m")


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print("usage: simavr_bridge.py FIRMWARE.elf [MCU] [F_CPU]", file=sys.stderr)
        return 2
    elf, mcu, f_cpu = (
        argv[1],
        (argv[2] if len(argv) > 2 else "atmega328p"),
        (argv[3] if len(argv) > 3 else "16000000"),
    )
    master, slave = os.openpty()
    tty.setraw(slave)
    print(f"simavr_bridge: UART0 on {os.ttyname(slave)}", flush=True)
    proc = subprocess.Popen(
        ["simavr", "-m", mcu, "-f", f_cpu, elf], stdout=subprocess.PIPE, stderr=subprocess.STDOUT
    )
    assert proc.stdout is not None
    try:
        for raw in proc.stdout:
            line = ANSI.sub(b"", raw.rstrip(b"\n"))
            if line.endswith(b".."):
                line = line[:-2] + b"\r\n"
            else:
                line += b"\n"
            if line.strip():
                os.write(master, line)
    except KeyboardInterrupt:
        pass
    finally:
        proc.terminate()
        proc.wait(timeout=5)
        os.close(master)
        os.close(slave)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
