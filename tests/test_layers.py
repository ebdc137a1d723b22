"""The packages form layers: recorder at the bottom, ccu/sim/analysis on it, web on top.

`python tests/test_layers.py [ROOT]` prints the import graph between the
packages (module- and function-level imports alike, from the AST).
"""

from __future__ import annotations

import ast
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("recorder", "analysis", "ccu", "sim", "web")
# what each package may import, besides itself
ALLOWED = {
    "recorder": set(),
    "ccu": {"recorder"},
    "sim": {"recorder"},
    "analysis": {"recorder"},
    "web": {"recorder", "analysis", "ccu", "sim"},
}
MAX_LINES = 400


def imports(root: Path) -> dict[tuple[str, str], list[str]]:
    """(from package, to package) -> the places (file:line) that import across."""
    edges: dict[tuple[str, str], list[str]] = defaultdict(list)
    for pkg in PACKAGES:
        for f in sorted((root / pkg).rglob("*.py")):
            tree = ast.parse(f.read_text(), str(f))
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    mods = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    mods = [node.module]
                else:
                    continue
                for m in mods:
                    top = m.split(".")[0]
                    if top in PACKAGES and top != pkg:
                        edges[(pkg, top)].append(f"{f.relative_to(root)}:{node.lineno}")
    return edges


def test_no_upward_import() -> None:
    bad = [
        f"{a} -> {b}: {', '.join(places)}"
        for (a, b), places in sorted(imports(ROOT).items())
        if b not in ALLOWED[a]
    ]
    assert not bad, "imports against the layers:\n" + "\n".join(bad)


def test_entry_points_respect_the_layers_too() -> None:
    """A plug-in is registered by the package that provides it, never by the recorder."""
    import tomllib

    eps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]
    for group, table in eps.items():
        assert group.startswith("twip."), group
        for name, target in table.items():
            assert target.split(".")[0] in ("sim", "ccu", "analysis"), (group, name, target)


def test_no_library_file_over_400_lines() -> None:
    long = [
        f"{f.relative_to(ROOT)}: {n} lines"
        for pkg in PACKAGES
        for f in sorted((ROOT / pkg).rglob("*.py"))
        if (n := len(f.read_text().splitlines())) > MAX_LINES
    ]
    assert not long, "\n".join(long)


def test_the_checker_sees_function_level_imports(tmp_path: Path) -> None:
    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir()
    (tmp_path / "recorder" / "x.py").write_text("def f():\n    from sim import robot\n")
    assert list(imports(tmp_path)) == [("recorder", "sim")]


if __name__ == "__main__":
    root = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT
    for (a, b), places in sorted(imports(root).items()):
        flag = "" if b in ALLOWED[a] else "   <- against the layers"
        print(f"{a:9} -> {b:9} {len(places):3} import(s){flag}")


def test_nothing_points_outside_the_repository() -> None:
    """The contract lives in docs/: no file sends a reader to documents twip does not ship."""
    import re
    import subprocess

    words = ["SP" + "EC", "MOD" + "EL" + r"\.md", r"\.\./" + "shared"]
    pat = re.compile(r"\b(" + "|".join(words) + r")")
    files = subprocess.run(
        ["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.split()
    hits = []
    for name in files:
        p = ROOT / name
        if p.suffix not in {".py", ".md", ".toml", ".txt", ".html", ".h", ".c", ".ino", ".json"}:
            continue
        for i, line in enumerate(p.read_text(errors="replace").splitlines(), 1):
            if pat.search(line):
                hits.append(f"{name}:{i}: {line.strip()}")
    assert not hits, "\n".join(hits)
