"""Plant and FCS in lockstep over loopback: hover holds h = 1000 m within 0.01 m for 60 s (truth log)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.e2e.conftest import PAPER, Launcher, fly

pytestmark = pytest.mark.e2e


def test_lockstep_hover_60s(launcher: Launcher, instance: int) -> None:
    run = fly(launcher, instance, PAPER, 60.0)
    t = run.truth["time_s"]
    h = -run.truth["state"][:, 5]
    assert t.size == 6000 and t[0] == 0.0 and t[-1] == pytest.approx(59.99)
    assert np.max(np.abs(h - 1000.0)) < 0.01
    faults = run.ground.snapshot(lambda rx: rx.faults)
    assert len(faults) >= 5900  # FAULTS streamed at 100 Hz of FCS time
    times_ms = np.array([f[0] for f in faults])
    assert times_ms[0] == 0 and times_ms[-1] == 59990
    assert all(f[1] & 0xFFFF0000 == 0 for f in faults)  # no actuator declared failed
