"""`twip-markers`: printable ArUco (DICT_4X4_50) marker sheets for the robot, arena and targets.

Each marker is drawn at its true printed size (the black square's side) with
half a cell of white quiet zone and its id and role printed under it, on A4 pages at the
chosen DPI. Print at 100 % ("actual size"), and check one marker with a ruler.

    twip-markers --out markers/      # robot 0 (11 cm), corners 46-49 (15 cm), targets 1-5 (10 cm)
    twip-markers --out markers/ --targets 1-12 --target-cm 8
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn

import cv2
import numpy as np

from ccu.vision import CORNER_IDS, DICT, ROBOT_ID
from recorder.errors import ConfigError, os_reason

A4_CM = (21.0, 29.7)
MARGIN_CM = 0.5


@dataclass(frozen=True)
class MarkerSpec:
    id: int
    size_cm: float
    role: str


def default_set(
    robot_cm: float, corner_cm: float, target_cm: float, targets: list[int]
) -> list[MarkerSpec]:
    out = [MarkerSpec(ROBOT_ID, robot_cm, "robot (top plate)")]
    names = ("top-left", "top-right", "bottom-right", "bottom-left")
    out += [
        MarkerSpec(i, corner_cm, f"arena corner {n}")
        for i, n in zip(CORNER_IDS, names, strict=True)
    ]
    out += [MarkerSpec(i, target_cm, "target") for i in targets]
    return out


def render_marker(spec: MarkerSpec, dpi: int) -> np.ndarray:
    """One marker with a one-cell quiet zone and a label, at print scale (grey image)."""
    px_per_cm = dpi / 2.54
    side = round(spec.size_cm * px_per_cm)
    side -= side % 6  # 4x4 data + border = 6 cells
    img = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(DICT), spec.id, side)
    cell = side // 6
    quiet = cell // 2  # half a cell of white; the page around it is white too
    img = cv2.copyMakeBorder(img, quiet, quiet, quiet, quiet, cv2.BORDER_CONSTANT, value=255)
    label_h = max(30, round(0.9 * px_per_cm))
    canvas = np.full((img.shape[0] + label_h, img.shape[1]), 255, np.uint8)
    canvas[: img.shape[0]] = img
    text = f"id {spec.id}  {spec.role}  {spec.size_cm:g} cm"
    scale = max(0.4, label_h / 60)
    cv2.putText(
        canvas,
        text,
        (quiet, img.shape[0] + int(label_h * 0.7)),
        cv2.FONT_HERSHEY_SIMPLEX,
        scale,
        0,
        max(1, int(scale * 2)),
        cv2.LINE_AA,
    )
    # a thin cutting outline
    cv2.rectangle(canvas, (0, 0), (canvas.shape[1] - 1, canvas.shape[0] - 1), 200, 1)
    return canvas


def pages(specs: list[MarkerSpec], dpi: int) -> list[np.ndarray]:
    """Shelf-pack the markers onto A4 pages."""
    px_per_cm = dpi / 2.54
    pw, ph = round(A4_CM[0] * px_per_cm), round(A4_CM[1] * px_per_cm)
    m = round(MARGIN_CM * px_per_cm)
    out: list[np.ndarray] = []
    page = np.full((ph, pw), 255, np.uint8)
    x = y = m
    row_h = 0
    used = False
    for spec in sorted(specs, key=lambda s: -s.size_cm):
        img = render_marker(spec, dpi)
        h, w = img.shape
        if w > pw - 2 * m or h > ph - 2 * m:
            raise ConfigError(f"marker {spec.id} ({spec.size_cm:g} cm) does not fit on A4")
        if x + w > pw - m:
            x, y, row_h = m, y + row_h + m // 2, 0
        if y + h > ph - m:
            out.append(page)
            page = np.full((ph, pw), 255, np.uint8)
            x, y, row_h, used = m, m, 0, False
        page[y : y + h, x : x + w] = img
        used = True
        x += w + m // 2
        row_h = max(row_h, h)
    if used:
        out.append(page)
    return out


def parse_ids(text: str) -> list[int]:
    ids: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        if "-" in part:
            a, b = (int(v) for v in part.split("-", 1))
            ids += list(range(a, b + 1))
        else:
            ids.append(int(part))
    bad = [i for i in ids if not 0 <= i < 50]
    if bad:
        raise ConfigError(f"DICT_4X4_50 has ids 0-49, not {bad}")
    return ids


def _check(a: argparse.Namespace) -> None:
    """Every option checked before a page is drawn: a `ConfigError` naming the option."""
    for opt, v in (
        ("--robot-cm", a.robot_cm),
        ("--corner-cm", a.corner_cm),
        ("--target-cm", a.target_cm),
    ):
        if not math.isfinite(v) or v <= 0:
            raise ConfigError(f"{opt} must be a finite number > 0, not {v:g}")
    if a.dpi <= 0:
        raise ConfigError(f"--dpi must be > 0, not {a.dpi}")
    p = a.out
    while not p.exists() and p.parent != p:
        p = p.parent
    if p.exists() and not p.is_dir():
        what = "is a file, not a folder" if p == a.out else f"cannot be created: {p} is a file"
        raise ConfigError(f"--out {a.out}: {what}")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: {message} (see --help)\n")


def main(argv: list[str] | None = None) -> int:
    ap = _Parser(
        prog="twip-markers",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--out", type=Path, default=Path("markers"), help="folder for the PNG pages")
    ap.add_argument("--dpi", type=int, default=300)
    ap.add_argument("--robot-cm", type=float, default=11.0, help="robot marker side (11)")
    ap.add_argument("--corner-cm", type=float, default=15.0, help="corner marker side (15)")
    ap.add_argument("--target-cm", type=float, default=10.0, help="target marker side (10)")
    ap.add_argument("--targets", default="1-5", help="target ids, e.g. 1-5,7 (1-45 are targets)")
    a = ap.parse_args(argv)
    try:
        _check(a)
        specs = default_set(a.robot_cm, a.corner_cm, a.target_cm, parse_ids(a.targets))
        sheets = pages(specs, a.dpi)
    except ValueError as e:
        print(f"twip-markers: {e}", file=sys.stderr)
        return 2
    try:
        a.out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        print(f"twip-markers: --out {a.out}: cannot create: {os_reason(e)}", file=sys.stderr)
        return 2
    for i, sheet in enumerate(sheets, 1):
        path = a.out / f"markers_page{i}.png"
        if not cv2.imwrite(str(path), sheet, [cv2.IMWRITE_PNG_COMPRESSION, 9]):
            print(f"twip-markers: {path}: cannot write", file=sys.stderr)
            return 1
        print(path)
    print(
        f"twip-markers: {len(specs)} markers on {len(sheets)} A4 pages at {a.dpi} dpi in "
        f"{a.out}/ (print at 100 %)",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
