"""Disk full anywhere in a campaign's ``--out``: exit 4 with one line naming the file, every file as it was
before the failed write, no ``.tmp`` left. In-process with a fault-injecting writer (ENOSPC at the file named),
and for real on a small tmpfs in a private mount namespace where the machine lets us make one (skipped with the
reason where it does not). The campaign plans only runs of a missing ACM: they end at once, nothing flies."""

from __future__ import annotations

import errno
import io
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from ground.campaign import cli as campaign_cli
from ground.campaign import output, report, results
from ground.campaign.output import CampaignOutputError
from ground.sim import build_parser
from plumbing.exits import EXIT_FAILED, EXIT_OUTPUT

ROOT = Path(__file__).resolve().parents[2]
CAMPAIGN = """[campaign]
name = "unflown"
acms = ["no_such_acm.toml"]
allocators = ["ca1", "ca2"]
seeds = 1
"""


def campaign_file(tmp_path: Path) -> Path:
    path = tmp_path / "unflown.toml"
    path.write_text(CAMPAIGN)
    return path


def run_main(campaign: Path, out: Path, *extra: str, warnings: bool = False) -> tuple[int, list[str]]:
    """The exit code and stderr lines of ``vtol-sim campaign``; without the warning line that names the unreadable
    ACM (every run of :data:`CAMPAIGN`'s), unless ``warnings``."""
    args = build_parser().parse_args(["campaign", str(campaign), "--out", str(out), "--no-progress", *extra])
    err = io.StringIO()
    code = campaign_cli.main(args, stderr=err)
    lines = err.getvalue().strip().splitlines()
    return code, [line for line in lines if warnings or not line.startswith("vtol-sim campaign: warning: ACM ")]


def snapshot(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def test_atomic_write_keeps_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "results.csv"
    path.write_text("old\n")

    def fill_the_disk(tmp: Path) -> None:
        tmp.write_text("half a ta")
        raise OSError("Error writing bytes to file. Detail: [errno 28] No space left on device")  # pyarrow's

    with pytest.raises(CampaignOutputError) as failed:
        output.atomic_write(path, fill_the_disk)
    assert str(failed.value) == (f"cannot write {path}: Error writing bytes to file. Detail: [errno 28] No space "
                                 f"left on device")
    assert path.read_text() == "old\n" and sorted(p.name for p in tmp_path.iterdir()) == ["results.csv"]


@pytest.mark.parametrize("target", ["results.parquet", "results.csv", "row.json", "truth.toml", "report.md",
                                    "verdict.json", "campaign.toml"])
def test_disk_full_at_any_file_exits_4_naming_it_and_keeps_the_results(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, target: str) -> None:
    campaign = campaign_file(tmp_path)
    out = tmp_path / "out"
    code, _ = run_main(campaign, out)
    assert code == EXIT_FAILED  # every run failed (no such ACM): the outputs are all written
    before = snapshot(out)
    assert target in {Path(name).name for name in before}

    real = output.atomic_write
    failed_at: list[Path] = []

    def disk_full_at_target(path: Path, write: object) -> None:
        if path.name != target:
            return real(path, write)
        failed_at.append(path)

        def half_then_enospc(tmp: Path) -> None:
            tmp.write_bytes(b"partial")
            raise OSError(errno.ENOSPC, "No space left on device")

        return real(path, half_then_enospc)

    for module in (output, results, report):
        monkeypatch.setattr(module, "atomic_write", disk_full_at_target)
    code, lines = run_main(campaign, out, "--resume")
    assert code == EXIT_OUTPUT
    assert lines == [f"vtol-sim campaign: error: cannot write {failed_at[0]}: No space left on device"]
    assert snapshot(out) == before  # every file as it was before the failed write, no temporary left


def _mount_namespace_tmpfs() -> str | None:
    """Why a private tmpfs cannot be mounted here (None when it can)."""
    if shutil.which("unshare") is None:
        return "no unshare(1) on this machine"
    probe = subprocess.run(["unshare", "-r", "-m", "sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt"],
                           capture_output=True, text=True, timeout=30)
    if probe.returncode != 0:
        return f"cannot mount a tmpfs in a private mount namespace: {probe.stderr.strip() or probe.returncode}"
    return None


def test_disk_full_on_a_real_small_tmpfs(tmp_path: Path) -> None:
    reason = _mount_namespace_tmpfs()
    if reason is not None:
        pytest.skip(reason)
    campaign = campaign_file(tmp_path)
    disk = tmp_path / "disk"
    disk.mkdir()
    out = disk / "out"
    sim = f"{sys.executable} -m ground.sim campaign {campaign} --out {out} --no-progress"
    # One shell in a private mount namespace (the tmpfs vanishes with it): a first campaign that fits, its
    # files copied out for the comparison, the rest of the disk filled, the campaign resumed on the full disk.
    script = (f"set -u; mount -t tmpfs -o size=512k tmpfs {disk} || exit 99; cd {ROOT}; "
              f"{sim} 2>/dev/null; echo first=$?; cp -a {out} {tmp_path}/before; "
              f"dd if=/dev/zero of={disk}/filler bs=4k 2>/dev/null; "
              f"{sim} --resume 2>{tmp_path}/stderr; echo second=$?; "
              f"find {out} -name '*.tmp' | wc -l | sed 's/^/tmp_files=/'; "
              f"diff -r {tmp_path}/before {out} >/dev/null && echo same=1 || echo same=0")
    done = subprocess.run(["unshare", "-r", "-m", "sh", "-c", script], capture_output=True, text=True,
                          timeout=300)
    facts = dict(line.split("=", 1) for line in done.stdout.split() if "=" in line)
    assert facts == {"first": str(EXIT_FAILED), "second": str(EXIT_OUTPUT), "tmp_files": "0", "same": "1"}, \
        (done.stdout, done.stderr)
    lines = [line for line in (tmp_path / "stderr").read_text().strip().splitlines()
             if not line.startswith("vtol-sim campaign: warning: ACM ")]  # its ACM cannot be read (CAMPAIGN)
    assert len(lines) == 1 and lines[0].startswith(f"vtol-sim campaign: error: cannot write {out}/"), lines
    assert lines[0].endswith("No space left on device"), lines
