"""What ``vtol-sim campaign`` checks before it flies (ground/campaign/cli.py): ``--resume`` goes on only with the
campaign that started its --out (another campaign's file, or an edited one, is refused with exit 2 and nothing in
--out changes), and an ACM that cannot be read is named at once, not only in the table."""

from __future__ import annotations

from pathlib import Path

from plumbing.exits import EXIT_USAGE
from tests.ground.test_campaign_disk_full import CAMPAIGN, run_main, snapshot


def test_resume_with_another_campaign_is_refused_and_changes_nothing(tmp_path: Path) -> None:
    first, out = tmp_path / "first.toml", tmp_path / "out"
    first.write_text(CAMPAIGN)
    code, _ = run_main(first, out)  # its ACM cannot be read: every run a failed row, nothing flies
    assert code == 1 and (out / "results.parquet").is_file() and (out / "campaign.toml").read_text() == CAMPAIGN
    before = snapshot(out)

    other = tmp_path / "other.toml"
    other.write_text(CAMPAIGN.replace('name = "unflown"', 'name = "another"'))
    code, lines = run_main(other, out, "--resume")
    assert code == EXIT_USAGE
    assert lines == [f"error: {out}: --resume: holds the results of the campaign in {out / 'campaign.toml'}, which "
                     f"differs from {other}: resume with that file, or choose another --out for this one"]
    assert snapshot(out) == before

    first.write_text(CAMPAIGN + "# edited\n")  # the same name, an edited file: two specifications all the same
    assert run_main(first, out, "--resume")[0] == EXIT_USAGE
    assert snapshot(out) == before


def test_resume_with_the_same_file_goes_on(tmp_path: Path) -> None:
    first, out = tmp_path / "first.toml", tmp_path / "out"
    first.write_text(CAMPAIGN)
    assert run_main(first, out)[0] == 1
    code, lines = run_main(first, out, "--resume")
    assert code == 1 and not any("--resume" in line for line in lines)
    assert (out / "campaign.toml").read_text() == CAMPAIGN


def test_without_resume_a_used_out_is_refused(tmp_path: Path) -> None:
    first, out = tmp_path / "first.toml", tmp_path / "out"
    first.write_text(CAMPAIGN)
    assert run_main(first, out)[0] == 1
    before = snapshot(out)
    code, lines = run_main(first, out)
    assert code == EXIT_USAGE and lines == [f"error: {out}: --out: holds a campaign's results: give --resume to go on "
                                            "with it, or choose another directory"]
    assert snapshot(out) == before


def test_an_unreadable_acm_is_named_before_anything_flies(tmp_path: Path) -> None:
    campaign, out = tmp_path / "typo.toml", tmp_path / "out"
    campaign.write_text(CAMPAIGN)
    code, lines = run_main(campaign, out, warnings=True)
    missing = tmp_path / "no_such_acm.toml"
    assert code == 1
    assert lines[0] == (f"vtol-sim campaign: warning: ACM 'no_such_acm.toml' cannot be read: {missing}: no such file: "
                        "its 2 runs are failed rows, no run can fly")


def test_results_without_the_copy_of_their_campaign_file_are_not_resumed(tmp_path: Path) -> None:
    first, out = tmp_path / "first.toml", tmp_path / "out"
    first.write_text(CAMPAIGN)
    assert run_main(first, out)[0] == 1
    (out / "campaign.toml").unlink()  # which campaign the rows are can no longer be told
    before = snapshot(out)
    code, lines = run_main(first, out, "--resume")
    assert code == EXIT_USAGE
    assert lines == [f"error: {out}: --resume: holds a campaign's results without {out / 'campaign.toml'}, the copy of "
                     "the file that started it, so which campaign they are cannot be told: choose another --out"]
    assert snapshot(out) == before


def test_a_copy_without_results_is_no_campaign_to_protect(tmp_path: Path) -> None:
    """A first attempt that ended before any row: another file may fly there, and its copy replaces the first."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "campaign.toml").write_text("# a campaign that never wrote a row\n")
    other = tmp_path / "other.toml"
    other.write_text(CAMPAIGN)
    assert run_main(other, out, "--resume")[0] == 1
    assert (out / "campaign.toml").read_text() == CAMPAIGN and (out / "results.parquet").is_file()


def test_a_locked_out_is_refused_before_any_warning(tmp_path: Path) -> None:
    from ground.outdir import OutDirLock
    from plumbing.exits import EXIT_LOCKED

    campaign, out = tmp_path / "typo.toml", tmp_path / "out"
    campaign.write_text(CAMPAIGN)
    with OutDirLock(out).acquire():  # another campaign writing there
        code, lines = run_main(campaign, out, warnings=True)
    assert code == EXIT_LOCKED and len(lines) == 1 and "another run is writing there" in lines[0]
