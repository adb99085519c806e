"""Fixtures for the plant's link and CLI tests: the paper vehicle, scripted peers, plant processes.

Every plant process is started with ``sys.executable -m sitl`` from the repository root and is always
stopped (terminate, wait with a timeout, kill) when the test ends, also on failure.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from sitl.config import PlantVehicle, load_vehicle
from sitl.plant import hover_trim
from tests.sitl.peer import CommandFn, LockstepPeer, constant_command

REPO = Path(__file__).resolve().parents[2]
PAPER_TOML = REPO / "configs" / "vehicles" / "paper.toml"
STOP_TIMEOUT_S = 10.0


@dataclass
class PlantProcess:
    """A running ``python -m sitl`` and where its output goes."""

    process: subprocess.Popen[bytes]
    stdout_path: Path
    stderr_path: Path

    def stderr(self) -> str:
        """What the process wrote on stderr so far."""
        return self.stderr_path.read_text()

    def wait(self, timeout_s: float = STOP_TIMEOUT_S) -> int:
        """Wait for the exit code."""
        return self.process.wait(timeout=timeout_s)

    def stop(self) -> None:
        """Terminate, wait, kill if it does not go."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=STOP_TIMEOUT_S)


@pytest.fixture(scope="session")
def paper_vehicle() -> PlantVehicle:
    """The paper's vehicle as the plant reads it."""
    return load_vehicle(PAPER_TOML)


@pytest.fixture(scope="session")
def trim_u(paper_vehicle: PlantVehicle) -> np.ndarray:
    """Hover trim actuator vector of the paper vehicle."""
    return hover_trim(paper_vehicle)[1]


@pytest.fixture
def make_peer(paper_vehicle: PlantVehicle, trim_u: np.ndarray) -> Iterator[Callable[..., LockstepPeer]]:
    """Factory of scripted peers on a free instance (default command: the hover trim); all closed at the end."""
    peers: list[LockstepPeer] = []

    def factory(command_fn: CommandFn | None = None, armed: bool = True) -> LockstepPeer:
        peer = LockstepPeer.open(
            paper_vehicle.u_min, paper_vehicle.u_max, command_fn or constant_command(trim_u), armed=armed
        )
        peers.append(peer)
        return peer

    yield factory
    for peer in peers:
        peer.close()


@pytest.fixture
def start_plant(tmp_path: Path) -> Iterator[Callable[..., PlantProcess]]:
    """Factory: start ``python -m sitl <args>``; every process is stopped at the end of the test."""
    processes: list[PlantProcess] = []

    def factory(*args: str, pass_fds: tuple[int, ...] = ()) -> PlantProcess:
        index = len(processes)
        stdout_path = tmp_path / f"plant{index}.out"
        stderr_path = tmp_path / f"plant{index}.err"
        with stdout_path.open("wb") as out, stderr_path.open("wb") as err:
            process = subprocess.Popen([sys.executable, "-m", "sitl", *args], cwd=REPO, stdout=out, stderr=err,
                                       pass_fds=pass_fds)
        plant = PlantProcess(process, stdout_path, stderr_path)
        processes.append(plant)
        return plant

    yield factory
    for plant in processes:
        plant.stop()
