"""``vtol-sim campaign --cold-start``: the switch back to fresh processes per run (ground/campaign/task.py, "Warm
start") reaches every run's task; without it every task asks for its worker's warm start server."""

from __future__ import annotations

from pathlib import Path

from ground.campaign.execute import ExecuteOptions, run_task
from ground.campaign.plan import plan_runs
from ground.campaign.spec import load_campaign
from ground.sim import build_parser


def test_cold_start_reaches_every_task(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text('[campaign]\nname = "w"\nacms = ["climb_step"]\nallocators = ["ca2", "ca3"]\nseeds = 2\n')
    runs = plan_runs(load_campaign(path))
    assert len(runs) == 4
    assert all(run_task(run, ExecuteOptions()).warm for run in runs)
    assert not any(run_task(run, ExecuteOptions(cold_start=True)).warm for run in runs)
    parser = build_parser()
    assert parser.parse_args(["campaign", str(path), "--out", "o", "--cold-start"]).cold_start is True
    assert parser.parse_args(["campaign", str(path), "--out", "o"]).cold_start is False


def test_the_warm_server_loads_every_kernel() -> None:
    """Every ``warm_up`` of the FCS and the plant (a module's compiled kernels, loaded from numba's cache) is in
    ``WARM_PRELOAD``: one left out is loaded again by every forked FCS or plant, in every run of a campaign."""
    import ast

    from ground.launch import WARM_PRELOAD

    root = Path(__file__).resolve().parents[2]
    defined = set()
    for package in ("fcs", "sitl"):
        for path in sorted((root / package).rglob("*.py")):
            tree = ast.parse(path.read_text(), filename=str(path))
            if any(isinstance(node, ast.FunctionDef) and node.name == "warm_up" for node in tree.body):
                defined.add(".".join(path.relative_to(root).with_suffix("").parts) + ":warm_up")
    assert defined, "no warm_up found: the scan is broken"
    assert defined <= set(WARM_PRELOAD), f"not preloaded: {sorted(defined - set(WARM_PRELOAD))}"
