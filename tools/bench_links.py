"""Lockstep speed of the plant + FCS over loopback: unsigned vs signed, and under simulation-link loss.

Each case starts ``python -m sitl`` (``--speed max --duration D``, ``--sim-loss P``) and ``python -m fcs --armed``
on a free instance, signed with a fresh key or not, and reads the plant's ``--stats`` (steps, wall time from the
first answer to the last step, re-sends, datagrams dropped). Cases are interleaved over ``--rounds`` rounds and
the medians are printed with the ratio to the unsigned lossless case of the same run.

    python tools/bench_links.py [--duration 20] [--rounds 3] [--method ca2]

The judged figures (issue "trusted links"): 5 % loss keeps >= 0.5 of the lossless speed.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import socket
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
from plumbing.ports import MAX_INSTANCE, instance_ports  # noqa: E402

PAPER = REPO / "configs" / "vehicles" / "paper.toml"
CASES = (("unsigned", False, 0.0), ("signed", True, 0.0), ("signed 5% loss", True, 0.05),
         ("signed 20% loss", True, 0.2))


def _free_instance() -> int:
    for n in range(600, MAX_INSTANCE + 1, 7):
        ok = True
        for port in instance_ports(n).by_use().values():
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                try:
                    s.bind(("127.0.0.1", port))
                except OSError:
                    ok = False
        if ok:
            return n
    raise RuntimeError("no free instance")


def run_case(signed: bool, loss: float, duration_s: float, method: str, seed: int, work: Path) -> dict:
    """One plant + FCS lockstep run; the plant's link counters."""
    instance = _free_instance()
    stats = work / f"stats_{instance}.json"
    key_args: list[str] = []
    if signed:
        key = work / "key"
        key.write_text(secrets.token_urlsafe(24) + "\n")
        os.chmod(key, 0o600)
        key_args = ["--key", str(key)]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    fcs = subprocess.Popen([sys.executable, "-m", "fcs", "--instance", str(instance), "--armed", "--method", method,
                            "--log-level", "warning", *key_args], cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    try:
        plant = subprocess.run([sys.executable, "-m", "sitl", "--instance", str(instance), "--speed", "max",
                                "--duration", repr(duration_s), "--sim-loss", repr(loss), "--loss-seed", str(seed),
                                "--stats", str(stats), "--log-level", "warning", *key_args],
                               cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
        if plant.returncode != 0:
            raise RuntimeError(f"plant exited {plant.returncode}: {plant.stderr[-2000:]}")
    finally:
        fcs.terminate()
        try:
            fcs.wait(timeout=10)
        except subprocess.TimeoutExpired:
            fcs.kill()
            fcs.wait()
    return json.loads(stats.read_text())["sim_link"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--method", default="ca2")
    args = parser.parse_args(argv)
    rates: dict[str, list[float]] = {name: [] for name, _, _ in CASES}
    extra: dict[str, list[dict]] = {name: [] for name, _, _ in CASES}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for name, signed, loss in CASES:
                c = run_case(signed, loss, args.duration, args.method, seed=r, work=Path(tmp))
                rates[name].append(c["steps"] / (c["run_wall_us"] * 1e-6))
                extra[name].append(c)
                print(f"round {r + 1} {name:16s} {rates[name][-1]:8.0f} steps/s  resends {c['resends']}  "
                      f"dropped out/in {c['loss_dropped_out']}/{c['loss_dropped_in']}", flush=True)
    base = statistics.median(rates["unsigned"])
    print(f"\n{'case':16s} {'steps/s (median)':>17s} {'x real time':>12s} {'ratio to unsigned':>18s}")
    for name, _, _ in CASES:
        m = statistics.median(rates[name])
        print(f"{name:16s} {m:17.0f} {m * 0.01:12.1f} {m / base:18.2f}")
    signed = statistics.median(rates["signed"])
    print(f"\n5% loss / signed lossless: {statistics.median(rates['signed 5% loss']) / signed:.2f} (judged >= 0.5)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
