"""ground.outdir: --out created and locked; a second holder is refused; bad directories name themselves."""

from __future__ import annotations

import fcntl
from pathlib import Path

import pytest

from ground.outdir import LOCK_NAME, OutDirError, OutDirLock, OutDirLocked


def test_lock_is_exclusive_and_released(tmp_path: Path) -> None:
    out = tmp_path / "a" / "b"
    with OutDirLock(out) as first:
        assert out.is_dir() and (out / LOCK_NAME).is_file() and first.held
        with pytest.raises(OutDirLocked, match=str(out)):
            OutDirLock(out).acquire()
        with open(out / LOCK_NAME) as other:  # anyone else's flock is refused too
            with pytest.raises(BlockingIOError):
                fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)
    assert not first.held
    with OutDirLock(out):
        pass
    assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME]


def test_bad_out_names_the_path_and_changes_nothing(tmp_path: Path) -> None:
    afile = tmp_path / "file"
    afile.write_text("keep")
    with pytest.raises(OutDirError) as refused:
        OutDirLock(afile).acquire()
    assert str(refused.value) == f"--out {afile}: exists and is not a directory"  # no "[Errno 20]" before it
    with pytest.raises(OutDirError, match=f"--out {afile / 'sub'}: cannot write there"):
        OutDirLock(afile / "sub").acquire()
    assert afile.read_text() == "keep" and sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_a_campaign_into_a_locked_out_exits_5_before_flying(tmp_path: Path) -> None:
    import io

    from ground.campaign import cli as campaign_cli
    from ground.sim import build_parser

    campaign = Path(__file__).resolve().parents[1] / "e2e" / "campaign_small.toml"
    out = tmp_path / "out"
    args = build_parser().parse_args(["campaign", str(campaign), "--out", str(out), "--no-progress"])
    err = io.StringIO()
    with OutDirLock(out):
        assert campaign_cli.main(args, stderr=err) == 5
    lines = err.getvalue().strip().splitlines()
    assert len(lines) == 1 and str(out) in lines[0] and "another run" in lines[0]
    assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME]  # nothing copied, nothing flown
