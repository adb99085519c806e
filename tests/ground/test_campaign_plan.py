"""Campaign files and their run plans, without flying: validation (file, key, reason), run count and ids, the
seeded draws (the same for every allocator, within their ranges, stable), truth overrides and commands."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from ground.campaign.plan import plan_runs
from ground.campaign.spec import CampaignError, Range, load_campaign
from ground.sim import build_parser, parse_fail

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs" / "vehicles" / "paper.toml"
SENSORS_DEFAULT = ROOT / "configs" / "plant" / "sensors_default.toml"
GOOD = """
[campaign]
name = "demo"
acms = ["acm1", "paper_tilt_stuck_acm2"]
allocators = ["ca1", "ca2", "ca3"]
seeds = 3

[mismatch]
mass_scale = [0.95, 1.05]
inertia_scale = [0.9, 1.1]
arm_scale = [0.97, 1.03]
thrust_scale = [0.95, 1.0]

[[failure]]
unit = "thrust"
type = "wrong"
instance = 1
factor = 0.7
t_s = [5.0, 15.0]

[[failure]]
unit = "tilt"
type = "stuck"
instance = 2
t_s = 12.0
"""


def write(tmp_path: Path, text: str, name: str = "c.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_runs_are_the_product_with_unique_stable_ids(tmp_path: Path) -> None:
    campaign = load_campaign(write(tmp_path, GOOD))
    runs = plan_runs(campaign)
    assert campaign.n_runs == len(runs) == 2 * 3 * 3 * (1 + 2)
    assert len({r.run_id for r in runs}) == len(runs)
    again = plan_runs(load_campaign(write(tmp_path, GOOD, "copy.toml")))
    assert [r.run_id for r in again] == [r.run_id for r in runs]
    assert [r.truth_toml for r in again] == [r.truth_toml for r in runs]
    assert runs[0].run_id.startswith("acm1-ca1-s0-nofail-")
    # an input that changes the run changes its id (so --resume never keeps a stale result)
    changed = plan_runs(load_campaign(write(tmp_path, GOOD.replace("[0.95, 1.05]", "[0.9, 1.05]"), "d.toml")))
    assert not {r.run_id for r in changed} & {r.run_id for r in runs}


def test_every_allocator_flies_the_same_draws(tmp_path: Path) -> None:
    runs = plan_runs(load_campaign(write(tmp_path, GOOD)))
    by_combination: dict[tuple, list] = {}
    for run in runs:
        key = (run.acm, run.seed, run.failure_label)
        by_combination.setdefault(key, []).append(run)
    assert len(by_combination) == 2 * 3 * 3
    for group in by_combination.values():
        assert sorted(r.allocator for r in group) == ["ca1", "ca2", "ca3"]
        assert len({(r.mismatch, r.truth_toml, r.failure_t_s, r.draw_seed) for r in group}) == 1
    # different seeds draw differently
    seeds = {r.seed: r.mismatch for r in runs if r.acm == "acm1" and r.failure is None and r.allocator == "ca1"}
    assert len(set(seeds.values())) == 3


def test_draws_lie_in_their_ranges_and_reach_the_truth_override(tmp_path: Path) -> None:
    runs = plan_runs(load_campaign(write(tmp_path, GOOD)))
    for run in runs:
        values = dict(run.mismatch)
        assert set(values) == {"mass_scale", "inertia_scale", "arm_scale", "thrust_scale.1", "thrust_scale.2"}
        assert 0.95 <= values["mass_scale"] <= 1.05 and 0.9 <= values["inertia_scale"] <= 1.1
        assert 0.97 <= values["arm_scale"] <= 1.03
        assert all(0.95 <= values[f"thrust_scale.{i}"] <= 1.0 for i in (1, 2))
        truth = tomllib.loads(run.truth_toml)["truth"]
        assert truth["vehicle"] == "paper"
        assert truth["mass_kg"] == pytest.approx(values["mass_scale"] * 1.0, rel=1e-15)
        assert truth["inertia_yy_kg_m2"] == pytest.approx(values["inertia_scale"] * 2.0, rel=1e-15)
        assert truth["position_x_m"] == pytest.approx([values["arm_scale"] * 1.0, values["arm_scale"] * -1.0])
        assert truth["thrust_scale"] == [values["thrust_scale.1"], values["thrust_scale.2"]]
        if run.failure is not None and run.failure.index == 0:
            assert 5.0 <= run.failure_t_s <= 15.0 and round(run.failure_t_s, 3) == run.failure_t_s
            assert "--fail" in run.run_args()
        elif run.failure is not None:
            assert run.failure_t_s == 12.0
        else:
            assert run.failure_t_s is None and "--fail" not in run.run_args()


def test_adding_a_mismatch_key_keeps_the_other_draws(tmp_path: Path) -> None:
    base = GOOD.replace("inertia_scale = [0.9, 1.1]\n", "")
    without = plan_runs(load_campaign(write(tmp_path, base, "a.toml")))
    with_it = plan_runs(load_campaign(write(tmp_path, GOOD, "b.toml")))
    for a, b in zip(without, with_it):
        assert dict(a.mismatch)["mass_scale"] == dict(b.mismatch)["mass_scale"]
        assert a.failure_t_s == b.failure_t_s


def test_command_reproduces_the_run_with_the_same_arguments(tmp_path: Path) -> None:
    runs = plan_runs(load_campaign(write(tmp_path, GOOD)))
    run = next(r for r in runs if r.failure is not None and r.failure.index == 0 and r.allocator == "ca2")
    command = run.command(tmp_path / "truth.toml", tmp_path / "repro")
    argv = command.split()
    assert argv[:3] == ["vtol-sim", "run", str(ROOT / "configs" / "acm" / "acm1.toml")]
    args = build_parser().parse_args(argv[1:])
    assert args.allocator == "ca2" and args.check and args.seed == run.draw_seed
    assert args.truth == tmp_path / "truth.toml" and args.out == tmp_path / "repro"
    assert args.fail == [parse_fail(f"{run.failure_t_s!r}:thrust:wrong:1:0.7")]


def test_an_unreadable_acm_makes_failed_runs_not_an_error(tmp_path: Path) -> None:
    text = GOOD.replace('acms = ["acm1", "paper_tilt_stuck_acm2"]', 'acms = ["acm1", "gone/missing.toml"]')
    runs = plan_runs(load_campaign(write(tmp_path, text)))
    broken = [r for r in runs if r.acm == "gone/missing.toml"]
    assert len(broken) == 27 and all(r.error and "no such file" in r.error and not r.files for r in broken)
    assert all(r.error is None and len(r.files) == 4 for r in runs if r.acm == "acm1")


@pytest.mark.parametrize(
    "edit,key,reason",
    [
        (('name = "demo"', 'name = "a b"'), "campaign.name", "letters, digits"),
        (('seeds = 3', 'seeds = 0'), "campaign.seeds", "1..10000"),
        (('seeds = 3', 'seeds = 1.5'), "campaign.seeds", "integer"),
        (('"ca3"]', '"ca4"]'), "campaign.allocators[2]", "must be one of pinv, ca1, ca2, ca3"),
        (('"ca3"]', '"ca1"]'), "campaign.allocators[2]", "repeats 'ca1'"),
        (('acms = ["acm1", "paper_tilt_stuck_acm2"]', 'acms = []'), "campaign.acms", "non-empty list"),
        (('acms = ["acm1", "paper_tilt_stuck_acm2"]', 'acms = ["acm1", "x/acm1.toml"]'), "campaign.acms[1]",
         "same ACM file name"),
        (('seeds = 3', 'seeds = 3\nsensors = "gps.toml"'), "campaign.sensors", "no such file"),
        (('seeds = 3', 'seeds = 3\nspeed = 2'), "campaign.speed", "unknown key"),
        (('seeds = 3', 'seeds = 3\nfcs_config = "nope.toml"'), "campaign.fcs_config", "no such file"),
        (('seeds = 3', 'seeds = 3\ntimeout_s = 0'), "campaign.timeout_s", "(0, 86400]"),
        (("mass_scale = [0.95, 1.05]", "mass_scale = [1.05, 0.95]"), "mismatch.mass_scale", "low must not exceed"),
        (("mass_scale = [0.95, 1.05]", "mass_scale = [0.0, 1.05]"), "mismatch.mass_scale.low", "(0, 10]"),
        (("mass_scale = [0.95, 1.05]", "mass_scale = 1.0"), "mismatch.mass_scale", "[low, high]"),
        (("thrust_scale = [0.95, 1.0]", "thrust_scale = [0.95, 2.5]"), "mismatch.thrust_scale.high", "(0, 2]"),
        (("mass_scale = [0.95, 1.05]", "drag_scale = [0.95, 1.05]"), "mismatch.drag_scale", "unknown key"),
        (("factor = 0.7\n", ""), "failure[0].factor", "required for type wrong"),
        (("instance = 1\n", "instance = 3\n"), "failure[0].instance", "thruster number 1..2"),
        (("t_s = 12.0", "t_s = 50.0"), "failure[1].t_s", "must be in [0, 40]"),
        (("t_s = 12.0", "t_s = 12.0005"), "failure[1].t_s", "whole number of milliseconds"),
        (("t_s = [5.0, 15.0]", "t_s = [15.0, 5.0]"), "failure[0].t_s", "low must not exceed"),
        (("t_s = 12.0", ""), "failure[1].t_s", "missing key"),
        (('type = "stuck"', 'type = "stuck"\ntarget = "fcs"'), "failure[1].target", "unknown key"),
    ],
)
def test_bad_campaign_names_file_key_and_reason(tmp_path: Path, edit: tuple[str, str], key: str, reason: str) -> None:
    old, new = edit
    assert old in GOOD
    path = write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(CampaignError) as info:
        plan_runs(load_campaign(path))
    assert info.value.path == str(path) and info.value.key == key, str(info.value)
    assert reason in info.value.reason, str(info.value)


def test_missing_file_and_bad_toml(tmp_path: Path) -> None:
    with pytest.raises(CampaignError, match="no such file"):
        load_campaign(tmp_path / "none.toml")
    with pytest.raises(CampaignError, match="invalid TOML"):
        load_campaign(write(tmp_path, "[campaign\n"))
    with pytest.raises(CampaignError, match=r"campaign: missing \[campaign\] table"):
        load_campaign(write(tmp_path, "[mismatch]\n"))


def test_failure_time_range_is_a_range(tmp_path: Path) -> None:
    campaign = load_campaign(write(tmp_path, GOOD))
    assert campaign.failures[0].t_s == Range(5.0, 15.0) and campaign.failures[1].t_s == 12.0
    assert campaign.failures[0].label == "thrust:wrong:1:0.7" and campaign.failures[1].label == "tilt:stuck:2"


@pytest.mark.parametrize("name,n_runs", [("small", 12), ("paper", 96)])
def test_shipped_campaigns_plan(name: str, n_runs: int) -> None:
    campaign = load_campaign(ROOT / "configs" / "campaigns" / f"{name}.toml")
    runs = plan_runs(campaign)
    assert len(runs) == n_runs and all(r.error is None for r in runs)
    assert {r.allocator for r in runs} == {"ca1", "ca2", "ca3"}


def test_vtol_sim_run_does_not_import_the_campaign_libraries() -> None:
    """dask, pandas, pyarrow and tqdm are imported by a campaign only (start-up time of every vtol-sim run)."""
    import subprocess
    import sys

    code = ("import sys, ground.sim; ground.sim.build_parser().parse_args(['run', 'acm1', '--allocator', 'ca1', "
            "'--out', 'o']); print(sorted(m for m in ('dask', 'distributed', 'pandas', 'pyarrow', 'tqdm') "
            "if m in sys.modules))")
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


def test_sensors_file_travels_with_the_run_and_its_command(tmp_path: Path) -> None:
    sensors = ROOT / "configs" / "plant" / "sensors_default.toml"
    runs = plan_runs(load_campaign(write(tmp_path, GOOD.replace("seeds = 3", 'seeds = 3\nsensors = "default"'))))
    for run in runs[:3]:
        assert dict(run.files)["sensors.toml"] == sensors.read_bytes() and run.sensors_file == sensors
        argv = run.command(tmp_path / "truth.toml", tmp_path / "repro").split()
        assert argv[argv.index("--sensors") + 1] == str(sensors)
        args = build_parser().parse_args(argv[1:])
        assert args.sensors == sensors and args.seed == run.draw_seed
    none = plan_runs(load_campaign(write(tmp_path, GOOD, "none.toml")))
    assert all("sensors.toml" not in dict(r.files) and r.sensors_file is None for r in none)
    assert not {r.run_id for r in none} & {r.run_id for r in runs}  # the sensors are part of a run's identity


def test_a_campaign_sensor_file_is_read_as_the_plant_reads_it(tmp_path: Path) -> None:
    """A sensor file the plant would refuse fails the campaign file at once, with the sensor file's key and reason,
    not in each of its runs after their processes started."""
    sensors = tmp_path / "gps.toml"
    sensors.write_text((SENSORS_DEFAULT.read_text()).replace("rate_hz = 10.0", "rate_hz = 7.0"))
    path = write(tmp_path, GOOD.replace('seeds = 3', 'seeds = 3\nsensors = "gps.toml"', 1))
    with pytest.raises(CampaignError) as info:
        load_campaign(path)
    assert info.value.key == "campaign.sensors", str(info.value)
    assert f"{sensors}: gps.rate_hz: must divide 100 Hz (got 7)" in info.value.reason, str(info.value)
    sensors.write_text(SENSORS_DEFAULT.read_text())
    assert load_campaign(path).sensors_file == sensors


def test_a_gps_failure_without_sensors_is_refused_before_anything_flies(tmp_path: Path) -> None:
    """Without sensors the FCS flies on the true state and refuses a GPS failure: a campaign [[failure]] of the GPS
    fails the file (its key), and an ACM whose timeline fails the GPS makes that ACM's runs failed rows with the
    reason; with sensors both plan."""
    gps = '[[failure]]\nunit = "gps"\ntype = "off"\ninstance = 0\nt_s = 2.0\n'
    text = GOOD.replace('acms = ["acm1", "paper_tilt_stuck_acm2"]', 'acms = ["acm1"]') + "\n" + gps
    with pytest.raises(CampaignError) as info:
        load_campaign(write(tmp_path, text))
    assert info.value.key == "failure[2].unit" and "needs the plant's sensors" in info.value.reason, str(info.value)
    sensed = text.replace("seeds = 3", 'seeds = 3\nsensors = "default"', 1)
    assert all(r.error is None for r in plan_runs(load_campaign(write(tmp_path, sensed))))

    acm = tmp_path / "gps_acm.toml"
    acm.write_text((ROOT / "configs" / "acm" / "climb_step.toml").read_text().replace(
        '"../vehicles/paper.toml"', f'"{PAPER}"') + '\n[[event]]\nt_s = 3.0\nkind = "fail"\nunit = "gps"\n'
                                                    'type = "off"\ninstance = 0\n')
    own = f'[campaign]\nname = "gps"\nacms = ["acm1", "{acm}"]\nallocators = ["ca2"]\nseeds = 2\n'
    runs = plan_runs(load_campaign(write(tmp_path, own)))
    broken = [r for r in runs if r.acm == str(acm)]
    assert broken and all(r.error and "GPS failure at t = 3 s needs the plant's sensors" in r.error for r in broken)
    assert all(r.error is None for r in runs if r.acm == "acm1")
    sensed = own + 'sensors = "default"\n'
    assert all(r.error is None for r in plan_runs(load_campaign(write(tmp_path, sensed))))
