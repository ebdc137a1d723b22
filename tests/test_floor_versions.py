"""The declared floors of the runtime dependencies really work.

tests/constraints-floor.txt pins every direct runtime dependency to the floor that
pyproject.toml declares ("name>=X" there, "name==X" here); the fast test keeps the
two equal. The slow test builds a virtual environment with exactly those versions
on Python 3.11 (cached in ~/.cache/twip-floor-venv-<hash>, a hash of the pins, the
interpreter and [test]'s pytest, so built again when one changes), checks it with
`pip check` and importlib.metadata, and runs a smoke job with its interpreter: every
module imports, a short simulated trial is recorded and reported, and a few fast
unit test files pass.

Building the venv (once per hash, ~1.4 GB) takes about 50 s here, downloads
included; a run with the venv cached about 13 s.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
import tomllib
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
CONSTRAINTS = ROOT / "tests" / "constraints-floor.txt"
PACKAGES = ("recorder", "analysis", "ccu", "sim", "web")
# third-party modules that the code imports only where it needs them
LAZY_IMPORTS = (
    "rerun",
    "uvicorn",
    "lz4.frame",
    "google.protobuf.descriptor_pb2",
    "foxglove_schemas_protobuf.CompressedImage_pb2",
    "foxglove",
)
UNIT_TESTS = ("tests/test_protocol.py", "tests/test_metrics.py", "tests/test_writer.py")
IN_CI = os.environ.get("CI", "").lower() not in ("", "0", "false", "no")
BUILD_TIMEOUT_S = 1500  # pip install of the floors, downloads included
RUN_TIMEOUT_S = 300
KEEP_UNUSED_DAYS = 14  # other floor venvs (older pins) unused that long are removed


def _pyproject() -> dict[str, Any]:
    with (ROOT / "pyproject.toml").open("rb") as f:
        return tomllib.load(f)


def declared_floors() -> dict[str, str]:
    """name -> X for each "name>=X" of [project] dependencies (the only form allowed)."""
    floors: dict[str, str] = {}
    for spec in _pyproject()["project"]["dependencies"]:
        req = Requirement(spec)
        specs = list(req.specifier)
        assert len(specs) == 1 and specs[0].operator == ">=", (
            f"{spec!r}: declare a runtime dependency as name>=FLOOR"
        )
        assert req.marker is None, f"{spec!r}: no environment markers here"
        floors[canonicalize_name(req.name)] = specs[0].version
    return floors


def pinned_floors() -> dict[str, str]:
    """name -> X for each "name==X" line of tests/constraints-floor.txt."""
    pins: dict[str, str] = {}
    for n, raw in enumerate(CONSTRAINTS.read_text().splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        req = Requirement(line)
        specs = list(req.specifier)
        assert len(specs) == 1 and specs[0].operator == "==", (
            f"{CONSTRAINTS.name}:{n}: {raw!r} is not name==VERSION"
        )
        assert not req.extras and req.marker is None, f"{CONSTRAINTS.name}:{n}: {raw!r}"
        name = canonicalize_name(req.name)
        assert name not in pins, f"{CONSTRAINTS.name}:{n}: {req.name} pinned twice"
        pins[name] = specs[0].version
    return pins


def test_constraints_pin_the_declared_floors() -> None:
    floors, pins = declared_floors(), pinned_floors()
    assert sorted(pins) == sorted(floors), (
        f"{CONSTRAINTS.name} must pin exactly the runtime dependencies: "
        f"missing {sorted(set(floors) - set(pins))}, extra {sorted(set(pins) - set(floors))}"
    )
    wrong = {n: (floors[n], pins[n]) for n in floors if Version(floors[n]) != Version(pins[n])}
    assert not wrong, f"declared floor != pinned floor (pyproject, {CONSTRAINTS.name}): {wrong}"
    # the floor venv is the runtime floors plus [test]: a test requirement on a runtime
    # dependency has to admit its floor, or that venv cannot be installed
    for spec in _pyproject()["project"]["optional-dependencies"]["test"]:
        req = Requirement(spec)
        name = canonicalize_name(req.name)
        if name in floors:
            assert req.specifier.contains(floors[name], prereleases=True), (
                f"[test] {spec!r} excludes the runtime floor {name}=={floors[name]}"
            )


# --- the slow test: a venv with the floors, and a smoke job run with it ------------


def _run(
    cmd: Sequence[str | Path],
    env: dict[str, str],
    timeout: float = RUN_TIMEOUT_S,
    cwd: Path = ROOT,
) -> subprocess.CompletedProcess[str]:
    r = subprocess.run(
        [str(c) for c in cmd],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )
    assert r.returncode == 0, (
        f"{' '.join(map(str, cmd))} exited {r.returncode}:\n{r.stdout[-6000:]}\n{r.stderr[-6000:]}"
    )
    return r


def _python311() -> str:
    """The floors are for Python 3.11 (the project's lowest)."""
    if sys.version_info[:2] == (3, 11):
        return sys.executable
    found = shutil.which("python3.11")
    if found:
        return found
    msg = "the floors are checked on Python 3.11, and there is no python3.11 on PATH"
    if IN_CI:
        pytest.fail(msg)
    pytest.skip(msg)


def _clean_env(venv: Path | None = None) -> dict[str, str]:
    """This environment without the outer venv and pytest's settings; `venv` first on PATH."""
    env = {
        k: v
        for k, v in os.environ.items()
        if k
        not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "VIRTUAL_ENV", "__PYVENV_LAUNCHER__")
        and not k.startswith("PYTEST_")
    }
    if venv is not None:
        env["VIRTUAL_ENV"] = str(venv)
        env["PATH"] = str(venv / "bin") + os.pathsep + env.get("PATH", "")
        # numba's cache beside sim/kernel.py belongs to the dev venv's numba: a
        # cache of another numba version is thrown away and rewritten
        env["NUMBA_CACHE_DIR"] = str(venv / "numba-cache")
    env.update(
        PIP_DISABLE_PIP_VERSION_CHECK="1",
        PIP_NO_INPUT="1",
        PYTHONUNBUFFERED="1",
        PYTHONDONTWRITEBYTECODE="1",
        MPLBACKEND="Agg",
    )
    return env


def _extra_requirements() -> list[str]:
    """What the venv needs beyond the pins: pytest as [test] asks, the build backend."""
    proj = _pyproject()
    pytest_req = [
        s
        for s in proj["project"]["optional-dependencies"]["test"]
        if canonicalize_name(Requirement(s).name) == "pytest"
    ]
    return [*pytest_req, *proj["build-system"]["requires"]]


def _cache_root() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")


@contextmanager
def _locked(path: Path) -> Iterator[None]:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _remove_unused_floor_venvs(keep: Path) -> None:
    """Floor venvs of other pins, unused for KEEP_UNUSED_DAYS, go (each is ~1 GB).

    Called with the lock held, so no other run is using one."""
    for other in keep.parent.glob("twip-floor-venv-*"):
        if other == keep or not other.is_dir():
            continue
        done = other / "floor-venv-complete"
        if done.exists() and time.time() - done.stat().st_mtime < KEEP_UNUSED_DAYS * 86400:
            continue
        shutil.rmtree(other, ignore_errors=True)


def _floor_venv(py: str) -> Path:
    """The cached venv with exactly the pinned floors (build it on first use)."""
    version = _run([py, "-c", "import sys; print(sys.version)"], _clean_env()).stdout.strip()
    extra = _extra_requirements()
    key = hashlib.sha256(
        b"\0".join([CONSTRAINTS.read_bytes(), version.encode(), "\n".join(extra).encode()])
    ).hexdigest()[:16]
    venv = _cache_root() / f"twip-floor-venv-{key}"
    done = venv / "floor-venv-complete"
    vpy = venv / "bin" / "python"
    if done.exists() and vpy.exists():
        ok = subprocess.run([vpy, "-c", ""], capture_output=True, env=_clean_env(venv))
        if ok.returncode == 0:
            done.touch()
            return venv
    # not there, half built, or its base interpreter is gone
    shutil.rmtree(venv, ignore_errors=True)
    env = _clean_env(venv)
    _run([py, "-m", "venv", venv], env)
    _run(
        [vpy, "-m", "pip", "install", "--progress-bar", "off", "-c", CONSTRAINTS,
         "-r", CONSTRAINTS, *extra],
        env,
        timeout=BUILD_TIMEOUT_S,
    )  # fmt: skip
    done.write_text(_run([vpy, "-m", "pip", "freeze"], env).stdout)
    _remove_unused_floor_venvs(venv)
    return venv


VERSIONS = """
import json, sys
from importlib.metadata import version
print(json.dumps({n: version(n) for n in sys.argv[1:]}))
"""

IMPORT_ALL = """
import importlib, pkgutil, sys
packages, lazy = sys.argv[1].split(","), sys.argv[2].split(",")
names = []
for p in packages:
    mod = importlib.import_module(p)
    names += [p] + [m.name for m in pkgutil.walk_packages(mod.__path__, p + ".")]
for n in names + lazy:
    importlib.import_module(n)
print(len(names), "modules from", importlib.import_module(packages[0]).__file__)
"""


@pytest.mark.slow
def test_the_floors_install_and_run(tmp_path: Path) -> None:
    pins = pinned_floors()
    py = _python311()
    # one run at a time per machine: the venvs are shared, and each run points its
    # editable twip at the checkout under test
    with _locked(_cache_root() / "twip-floor-venv.lock"):
        venv = _floor_venv(py)
        env = _clean_env(venv)
        vpy = venv / "bin" / "python"

        # exactly the floors, and nothing broken
        _run([vpy, "-m", "pip", "check"], env)
        got = json.loads(_run([vpy, "-c", VERSIONS, *pins], env).stdout)
        wrong = {n: (v, got[n]) for n, v in pins.items() if Version(got[n]) != Version(v)}
        assert not wrong, f"pinned floor != installed version: {wrong}"

        # this checkout, on top (its own requirements must hold with the floors)
        _run(
            [vpy, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "-e", ROOT],
            env,
        )
        _run([vpy, "-m", "pip", "check"], env)

        # every module imports, warnings being errors as in the test suite
        r = _run(
            [vpy, "-W", "error", "-c", IMPORT_ALL, ",".join(PACKAGES), ",".join(LAZY_IMPORTS)],
            env,
            cwd=tmp_path,
        )
        assert f"modules from {ROOT / PACKAGES[0]}" in r.stdout, r.stdout

        # a short simulated trial, recorded and reported by the console scripts
        bin_ = venv / "bin"
        assert "--scenario" in _run([bin_ / "twip-record", "--help"], env).stdout
        out = tmp_path / "trials"
        _run(
            [bin_ / "twip-record", "--port", "sim", "--scenario", "speed_bump",
             "--payload-g", "20", "--duration", "4", "--out", out, "--quiet"],
            env,
            cwd=tmp_path,
        )  # fmt: skip
        assert len(list(out.glob("*.mcap"))) == 1
        rep = json.loads(_run([bin_ / "twip-report", out, "--json", "-"], env, cwd=tmp_path).stdout)
        assert not rep["errors"], rep["errors"]
        (trial,) = rep["trials"]
        assert trial["scenario"] == "speed_bump" and trial["payload_g"] == 20
        assert trial["telemetry_rate_hz"] > 10, trial
        assert trial["peak_pitch_deg"] is not None, trial

        # a few fast unit test files, with this checkout's conftest
        # the floor venv has pytest alone: no xdist, so not the suite's -n
        opts = ["-o", "addopts=-ra --strict-markers"]
        _run([vpy, "-m", "pytest", "-q", "-p", "no:cacheprovider", *opts, *UNIT_TESTS], env)
