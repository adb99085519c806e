"""``--instances A-B`` on ``vtol-sim run``, ``compare`` and ``campaign``: parsed and checked, a run takes a free
instance inside the range only (a range whose every instance is busy is exit 6, naming the range, before anything
starts), and a campaign passes the range to each of its runs."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from ground.campaign.execute import ExecuteOptions, run_task
from ground.campaign.plan import plan_runs
from ground.campaign.spec import load_campaign
from ground.launch import MAX_INSTANCE, PortBusy, find_free_instance, instance_range
from ground.ports import ground_port
from ground.sim import build_parser, main
from plumbing.exits import EXIT_PORT_BUSY, EXIT_USAGE


@pytest.mark.parametrize("text, bounds", [("3-7", (3, 7)), ("5", (5, 5)), ("0-0", (0, 0)),
                                          (f"1-{MAX_INSTANCE}", (1, MAX_INSTANCE))])
def test_ranges_parse(text: str, bounds: tuple[int, int]) -> None:
    assert instance_range(text) == bounds


@pytest.mark.parametrize("text", ["7-3", "a-b", "-1-4", "1-", f"1-{MAX_INSTANCE + 1}", ""])
def test_bad_ranges_are_refused(text: str) -> None:
    with pytest.raises(ValueError, match="--instances must be A-B"):
        instance_range(text)


def test_every_command_takes_the_option_and_not_with_instance(capsys: pytest.CaptureFixture) -> None:
    parser = build_parser()
    for argv in (["run", "acm1", "--allocator", "ca1", "--out", "o"], ["compare", "acm1", "--out", "o"],
                 ["campaign", "c.toml", "--out", "o"]):
        assert parser.parse_args([*argv, "--instances", "40-49"]).instances == (40, 49)
        assert parser.parse_args(argv).instances is None
    assert main(["run", "acm1", "--allocator", "ca1", "--out", "o", "--instances", "9-2"]) == EXIT_USAGE
    assert "--instances must be A-B" in capsys.readouterr().err
    assert main(["run", "acm1", "--allocator", "ca1", "--out", "o", "--instances", "2-9", "--instance", "3"]) \
        == EXIT_USAGE
    assert "not allowed with argument" in capsys.readouterr().err


def test_a_free_instance_is_taken_inside_the_range_only() -> None:
    held = []
    try:
        for n in (301, 302):  # hold the ground port of 301 and 302: 303 is the only free one of 301..303
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind(("127.0.0.1", ground_port(n)))
            held.append(sock)
        picks = {find_free_instance(low=301, high=303) for _ in range(20)}
        if picks != {303}:
            pytest.skip(f"instance 303 in use on this host meanwhile: {picks}")
        with pytest.raises(PortBusy, match="no free instance in 301..302"):
            find_free_instance(low=301, high=302)
    finally:
        for sock in held:
            sock.close()


def test_run_with_a_busy_range_exits_6_before_starting_anything(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", ground_port(311)))
        code = main(["run", "acm1", "--allocator", "ca1", "--out", str(tmp_path / "out"), "--instances", "311-311",
                     "--no-figures", "--no-progress"])
    assert code == EXIT_PORT_BUSY
    assert "no free instance in 311..311" in capsys.readouterr().err
    assert not (tmp_path / "out" / "flight.tlog").exists()


def test_a_campaign_passes_the_range_to_every_run(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text('[campaign]\nname = "i"\nacms = ["acm1"]\nallocators = ["ca1", "ca2"]\nseeds = 1\n')
    runs = plan_runs(load_campaign(path))
    for run in runs:
        args = run_task(run, ExecuteOptions(instances=(40, 49))).args
        assert args[-2:] == ("--instances", "40-49") and list(args[:-2]) == run.run_args()
        assert run_task(run, ExecuteOptions()).args == tuple(run.run_args())
