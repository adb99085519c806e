"""Failsafes through the real plant and FCS (lockstep): a plain DISARM in flight is refused; a forced one ramps
the thrusts to 0 with the armed bit set until they are there, so the plant's truth log shows no rate violation
(before, the plant zeroed the thrust the moment the bit cleared: a 4.9 N step)."""

from __future__ import annotations

import numpy as np
import pytest
from plumbing.dialect import mavlink2

from ground.metrics import count_violations, float32_tolerance
from tests.e2e.conftest import PAPER, GroundClient, Launcher, fly

pytestmark = pytest.mark.e2e

DISARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM


def test_forced_disarm_in_flight_ramps_thrust_to_zero_without_a_rate_violation(launcher: Launcher,
                                                                                  instance: int) -> None:
    results: dict[str, int] = {}

    def disarm(ground: GroundClient) -> None:
        ground.wait(lambda rx: bool(rx.faults) and rx.faults[-1][0] >= 1000, 30.0, "1 s of flight")
        results["plain"] = ground.command(DISARM, 0.0)
        results["forced"] = ground.command(DISARM, 0.0, 21196.0)

    # The two disarms are untimed commands: they land at a simulation time set by their wall time. At twice real
    # time the forced one lands before 6 s of the 8 s flight unless the two round trips take 2.5 s of wall time.
    run = fly(launcher, instance, PAPER, 8.0, during=disarm, speed="2")
    assert results == {"plain": mavlink2.MAV_RESULT_DENIED, "forced": mavlink2.MAV_RESULT_ACCEPTED}
    truth = run.truth
    thrust = truth["actuator_command"][:, :2]
    steps = np.rint(truth["time_s"] / 0.01).astype(np.int64)
    viol = count_violations(truth["actuator_command"], steps, truth["u_min"], truth["u_max"], truth["rate_limit"],
                            float32_tolerance(truth["u_min"], truth["u_max"]))
    assert viol.total == 0, viol
    # The ramp: from hover thrust (4.9 N) to 0 at 4 N/s takes 1.23 s; it ends inside the 8 s flight.
    assert np.all(thrust[-50:] == 0.0) and np.all(thrust[:100] > 4.0)
    falling = np.flatnonzero(np.any(np.diff(thrust, axis=0) < -1e-6, axis=1))
    assert falling.size >= 110                                   # a ramp, not a step
    np.testing.assert_allclose(np.diff(thrust, axis=0)[falling[5:-5]], -0.04, atol=1e-5)
    assert any("FAULT SET DISARMING" in t for t in run.ground.rx.texts)
    assert any("disarm refused: armed in flight" in t for t in run.ground.rx.texts)
