"""In CI (CI=true) a skipped test is a failure with the skip's reason (tests/conftest.py)."""

from __future__ import annotations

import pytest

from . import conftest

SUITE = """
import pytest

def test_passes():
    pass

@pytest.mark.skipif(True, reason="Debian's chromium is not installed")
def test_marked_skip():
    pass

def test_skips_itself():
    pytest.skip("simavr is not installed")

@pytest.fixture
def avr():
    pytest.skip("avr-gcc is not installed")

def test_fixture_skips(avr):
    pass

@pytest.mark.xfail(strict=False, reason="issue 12 in progress")
def test_xfail():
    assert False

@pytest.mark.xfail(strict=False, reason="issue 12 in progress")
def test_xpass():
    pass
"""

SKIPPED_MODULE = """
import pytest

pytest.importorskip("no_such_module_for_twip")

def test_never_runs():
    pass
"""

ALLOWED = """
import pytest

def test_needs_a_tmpfs():
    pytest.skip("cannot mount a tmpfs here (not root?)")

def test_needs_a_tmpfs_too():
    pytest.skip("mount is not installed")

def test_not_allowed():
    pytest.skip("cannot mount a tmpfs here (not root?)")
"""


def run(pytester: pytest.Pytester, ci: str | None) -> pytest.RunResult:
    """Run the generated suite under this project's CI hook, with CI set to `ci`."""
    mp = pytest.MonkeyPatch()
    try:
        if ci is None:
            mp.delenv("CI", raising=False)
        else:
            mp.setenv("CI", ci)
        return pytester.runpytest_inprocess(
            "-p", "no:cacheprovider", "--import-mode=importlib", "-rA", plugins=[conftest]
        )
    finally:
        mp.undo()


@pytest.mark.parametrize("ci", [None, "false", ""])
def test_outside_ci_a_skip_is_a_skip(pytester: pytest.Pytester, ci: str | None) -> None:
    pytester.makepyfile(test_suite=SUITE)
    r = run(pytester, ci)
    r.assert_outcomes(passed=1, skipped=3, xfailed=1, xpassed=1)
    assert r.ret == pytest.ExitCode.OK


def test_in_ci_every_skip_fails_with_its_reason(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(test_suite=SUITE)
    r = run(pytester, "true")
    # a skip in setup (a skipif mark, a fixture) is an error, one in the test a failure;
    # xfail is not a skip and is left alone
    r.assert_outcomes(passed=1, failed=1, errors=2, xfailed=1, xpassed=1)
    assert r.ret == pytest.ExitCode.TESTS_FAILED
    r.stdout.fnmatch_lines_random(
        [
            "*skipped in CI (CI=true), which counts as a failure: Debian's chromium is not*",
            "*skipped in CI (CI=true), which counts as a failure: simavr is not installed*",
            "*skipped in CI (CI=true), which counts as a failure: avr-gcc is not installed*",
        ]
    )
    r.stdout.no_fnmatch_line("SKIPPED*")


def test_in_ci_a_module_skipped_at_import_fails(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(test_mod=SKIPPED_MODULE)
    r = run(pytester, None)
    r.assert_outcomes(skipped=1)
    assert r.ret == pytest.ExitCode.NO_TESTS_COLLECTED
    r = run(pytester, "true")
    r.assert_outcomes(errors=1)
    assert r.ret == pytest.ExitCode.INTERRUPTED  # a collection error stops the run
    r.stdout.fnmatch_lines(
        ["*skipped in CI (CI=true), which counts as a failure:*no_such_module_for_twip*"]
    )


def test_in_ci_only_an_allowed_skip_with_its_reason_passes(
    pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(
        conftest,
        "CI_ALLOWED_SKIPS",
        {
            "test_allowed.py::test_needs_a_tmpfs": "cannot mount a tmpfs",
            "test_allowed.py::test_needs_a_tmpfs_too": "cannot mount a tmpfs",
        },
    )
    pytester.makepyfile(test_allowed=ALLOWED)
    r = run(pytester, "true")
    r.assert_outcomes(skipped=1, failed=2)
    r.stdout.fnmatch_lines_random(
        [
            "SKIPPED *test_allowed.py:*: cannot mount a tmpfs here (not root?)",
            "FAILED test_allowed.py::test_needs_a_tmpfs_too - *: mount is not installed",
            "FAILED test_allowed.py::test_not_allowed - *: cannot mount a tmpfs here*",
        ]
    )


def test_the_allowed_skips_are_real_tests_with_those_reasons() -> None:
    """An allowance must not outlive its test, nor cover a different skip."""
    for nodeid, reason in conftest.CI_ALLOWED_SKIPS.items():
        path, name = nodeid.split("::")
        source = (conftest.ROOT / path).read_text()
        assert f"def {name}(" in source, nodeid
        assert f'"{reason}' in source, (nodeid, reason)
