"""MAVProxy 1.8.75 as a second ground station, driven through its console (stdin), against the plant and the
FCS in lockstep paced to real time: it finds the FCS, fetches the parameters at once (the FCS NAKs MAVFTP, so
MAVProxy falls back to the parameter protocol without waiting for its FTP time-outs), sets one, reads
AUTOPILOT_VERSION, arms, switches mode (velocity = MAVProxy's CIRCLE, docs/decisions/wire.md WIR-17) and injects a failure
the FCS then reports. SYS_STATUS says what the FCS has (no "fence breach")."""

from __future__ import annotations

import pytest

from tests.e2e.conftest import GCS_BASE, SHORT_REALTIME, SIX_FAN, STEP, Launcher
from tests.e2e.test_process_messages import wait_for
from tests.e2e.mavproxy_harness import MavProxyFactory, mavproxy  # noqa: F401 - the fixture

pytestmark = [pytest.mark.e2e, pytest.mark.realtime, SHORT_REALTIME]  # the plant paced to the wall clock (--speed 1)

CAPABILITIES = 8192 | 2 | 128 | 64  # MAVLINK2 | PARAM_FLOAT | SET_POSITION_TARGET_LOCAL_NED | SET_ATTITUDE_TARGET
N_PARAMS = 23  # at least: CA_*, NDI_K_*, OUT_K_*, SP_QUEUED, LIM_*
STREAMS = (1, 30, 32, 83, 85, 250, 252, 375)  # SYS_STATUS, ATTITUDE, LOCAL_POSITION_NED, ATTITUDE_TARGET,
# POSITION_TARGET_LOCAL_NED, DEBUG_VECT, NAMED_VALUE_INT, ACTUATOR_OUTPUT_STATUS
T = 30.0  # seconds: generous bounds for a loaded 2-core machine; the checks are on what arrives, not when


def test_mavproxy_console(launcher: Launcher, instance: int, mavproxy: MavProxyFactory) -> None:  # noqa: F811
    proxy = mavproxy(GCS_BASE + STEP * instance)
    launcher.fcs(instance, SIX_FAN)
    launcher.sitl(instance, SIX_FAN, None, speed="1")
    proxy.expect(r"Detected vehicle 1:1", 60.0)
    for msg_id in STREAMS:  # 10 Hz instead of 100: a pure-Python MAVProxy on a loaded machine keeps up (README)
        mark = proxy.send(f"long SET_MESSAGE_INTERVAL {msg_id} 100000")
        proxy.expect(r"SET_MESSAGE_INTERVAL: ACCEPTED", T, since=mark)
    mark = proxy.send("param fetch")
    received = proxy.expect(r"Received (\d+) parameters", T, since=mark)
    assert int(received.group(1)) >= N_PARAMS  # the whole table (others may add parameters)
    assert not [line for line in proxy.output(mark) if "FTP: request timed out" in line]

    proxy.send("param set CA_IMAX 6")
    fcs_log = launcher.tmp / "fcs.log"
    wait_for(lambda: "parameter CA_IMAX = 6" in fcs_log.read_text(errors="replace"), T, "the FCS to apply CA_IMAX")
    for _ in range(50):  # `param show` prints MAVProxy's copy: ask until the FCS's echo has reached it
        shown = proxy.expect(r"CA_IMAX\s+(\S+)", T, since=proxy.send("param show CA_IMAX"))
        if float(shown.group(1)) == 6.0:
            break
    assert float(shown.group(1)) == 6.0, proxy.output()[-5:]

    proxy.send("version")
    proxy.poll("status AUTOPILOT_VERSION", rf"AUTOPILOT_VERSION \{{capabilities : {CAPABILITIES},", T)

    mark = proxy.send("arm throttle")
    proxy.expect(r"COMPONENT_ARM_DISARM: ACCEPTED", T, since=mark)
    proxy.expect(r"^ARMED", T, since=mark)

    mark = proxy.send("mode CIRCLE")  # = velocity mode (custom_mode 1)
    proxy.expect(r"DO_SET_MODE: ACCEPTED", T, since=mark)
    proxy.expect(r"Mode CIRCLE", T, since=mark)

    # the FCS's own state as MAVProxy sees it: sensors present/enabled/healthy, AHRS and control loops up
    proxy.poll("status SYS_STATUS", r"SYS_STATUS \{onboard_control_sensors_present : \d+", T)
    sys_status = next(line for line in reversed(proxy.output()) if "SYS_STATUS {" in line)
    sys_status = sys_status[sys_status.index("SYS_STATUS {"):]
    fields = dict(part.split(" : ") for part in sys_status[len("SYS_STATUS {"):-1].split(", "))
    present, enabled, health = (int(fields[f"onboard_control_sensors_{k}"]) for k in ("present", "enabled", "health"))
    ahrs, motors, rate_control = 1 << 21, 1 << 15, 1 << 10
    assert present & ahrs and present & motors and present & rate_control and not present & (1 << 20)  # no fence
    assert enabled & motors and enabled & rate_control  # armed
    assert health & present == present

    mark = proxy.send("long INJECT_FAILURE 101 1 1 0 0 0 0")  # thrust of fan 1 OFF, in the plant
    proxy.expect(r"FAULT SET ACTUATOR_0_FAILED", T, since=mark)

    everything = "\n".join(proxy.output())
    assert "fence breach" not in everything
    assert "COMMAND_LIMITED" not in everything  # the switch to velocity mode at hover raised no limit note
