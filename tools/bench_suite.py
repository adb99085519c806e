"""Test-suite benchmark: ``make test`` now against ``make test`` of an earlier commit, on the same machine in one run.

Run from the repository root::

    python tools/bench_suite.py                    # against efbc3ff (the first version, 853 tests)
    python tools/bench_suite.py --base COMMIT      # any earlier commit with a `make test`
    python tools/bench_suite.py --work DIR         # keep the earlier tree and its venv in DIR (reused next time)

The earlier commit is exported (``git archive``) into a directory of its own and set up by its own Makefile (its
``.venv/.installed`` target; not timed). Then, one after another, never side by side:

1. the earlier suite, as its ``make test`` runs it (wall clock);
2. this tree's suite, as ``make test`` runs it (the ``kernels`` step included: it only checks the cache here);
3. this tree's tests that the earlier commit also had, by the same node id, with ``make test``'s own pytest
   commands (read from ``make -n test``) and the ids in a pytest argument file.

It prints the wall time and the test count of each, and the ratios: the whole suite against the earlier one
(this suite has more tests), and the earlier commit's tests as they are today against themselves then. Tests
the earlier commit had that are gone or renamed are counted and left out of (3). Wall clock of a whole suite
run is what a developer waits for; the machine's load moves it, so quote a quiet machine and one run at a time.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import signal
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FIRST_VERSION = "efbc3ff"
SUITE_TIMEOUT_S = 3600.0
SUMMARY = re.compile(r"^=*\s*(?:\d+ failed, )?(\d+) passed\b.* in [0-9.]+s", re.MULTILINE)
FAILED = re.compile(r"^=*\s*(\d+) failed\b.* in [0-9.]+s", re.MULTILINE)
TESTS_FAILED = 1  # pytest's exit code when some tests failed
NO_TESTS_SELECTED = 5  # pytest's exit code when a marker expression selects none of the given ids


def run(argv: list[str], cwd: Path, what: str, timeout_s: float = SUITE_TIMEOUT_S,
        allowed: tuple[int, ...] = (0,)) -> tuple[float, str]:
    """Run ``argv`` in ``cwd``; its wall time and output. Fails with the output's tail on another exit code."""
    start = time.perf_counter()
    # a session of its own: on a timeout or Ctrl-C the whole group goes (make, pytest, its workers and whatever
    # they started), not make alone
    proc = subprocess.Popen(argv, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        output, _ = proc.communicate(timeout=timeout_s)
    except BaseException:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        raise
    wall_s = time.perf_counter() - start
    if proc.returncode not in allowed:
        tail = "\n".join(output.splitlines()[-20:])
        raise SystemExit(f"bench_suite: {what} exited {proc.returncode}:\n{tail}")
    return wall_s, output


def failed(output: str) -> int:
    """The failed tests of pytest's summary lines in ``output`` ("N failed, M passed ... in T s"), summed."""
    return sum(int(m.group(1)) for m in FAILED.finditer(output))


def passed(output: str) -> int:
    """The passed tests of pytest's summary lines in ``output`` ("N passed[, M skipped] in T s"), summed."""
    return sum(int(m.group(1)) for m in SUMMARY.finditer(output))


def export(base: str, work: Path) -> Path:
    """The tree of commit ``base`` in ``work/tree`` (exported once), set up by its own Makefile."""
    tree = work / "tree"
    if not (tree / "Makefile").is_file():
        tree.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "archive", "--format=tar", base], cwd=REPO, capture_output=True,
                                 check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
    run(["make", "-s", ".venv/.installed"], tree, f"the set-up of {base}")
    return tree


def node_ids(tree: Path) -> list[str]:
    """Every test id that ``pytest --collect-only`` lists in ``tree`` (with the tree's own venv)."""
    _, out = run([str(tree / ".venv" / "bin" / "python"), "-m", "pytest", "--collect-only", "-q"], tree,
                 f"collecting the tests of {tree}")
    return [line.strip() for line in out.splitlines() if "::" in line]


def pytest_commands(tree: Path = REPO) -> list[str]:
    """``make test``'s pytest command lines, as make would run them in ``tree``."""
    _, out = run(["make", "-s", "-n", "test"], tree, "make -n test")
    commands = [line for line in out.splitlines() if " -m pytest " in line]
    if not commands:
        raise SystemExit("bench_suite: make -n test shows no pytest command")
    return commands


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", default=FIRST_VERSION, help=f"the earlier commit (default {FIRST_VERSION})")
    parser.add_argument("--work", type=Path, help="where to keep the earlier tree and its venv (default: a "
                                                  "temporary directory, removed at the end)")
    args = parser.parse_args(argv)
    work = args.work or Path(tempfile.mkdtemp(prefix="bench-suite-"))
    try:
        tree = export(args.base, work)
        base_ids = node_ids(tree)
        ours = set(node_ids(REPO))
        common = [i for i in base_ids if i in ours]
        ids_file = work / "common_ids.txt"
        ids_file.write_text("".join(f"{i}\n" for i in common))
        print(f"earlier commit {args.base}: {len(base_ids)} tests; this tree: {len(ours)}; "
              f"by the same id in both: {len(common)} ({len(base_ids) - len(common)} gone or renamed)", flush=True)

        # the earlier suite as its make test runs it, every pytest command of it even when one has failing tests
        # (a suite that fails on this machine is still timed whole; its failures are counted and printed)
        base_s, _ = run(["make", "-s", "kernels"], tree, f"make kernels of {args.base}")
        base_n = base_failed = 0
        for command in pytest_commands(tree):
            wall_s, out = run(["bash", "-c", command], tree, f"make test of {args.base}", allowed=(0, TESTS_FAILED))
            base_s += wall_s
            base_n += passed(out)
            base_failed += failed(out)
        print(f"earlier suite (its make test):             {base_s:7.1f} s  {base_n} passed, {base_failed} failed",
              flush=True)
        now_s, out = run(["make", "-s", "test"], REPO, "make test")
        now_n = passed(out)
        print(f"this suite (make test):                    {now_s:7.1f} s  {now_n} passed", flush=True)
        common_s, common_n = 0.0, 0
        for command in pytest_commands():
            wall_s, out = run(["bash", "-c", f"{command} @{ids_file}"], REPO, "the earlier tests here",
                              allowed=(0, NO_TESTS_SELECTED))
            common_s += wall_s
            common_n += passed(out)
        print(f"the earlier tests here (make test's pytest): {common_s:7.1f} s  {common_n} passed", flush=True)
        print(f"whole suite: earlier / now {base_s / now_s:.2f}x (now {now_n / max(base_n, 1):.2f}x the tests); "
              f"the earlier tests: then / now {base_s / common_s:.2f}x; per test {base_s / base_n:.3f} s then, "
              f"{now_s / now_n:.3f} s now ({(base_s / base_n) / (now_s / now_n):.2f}x)")
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
