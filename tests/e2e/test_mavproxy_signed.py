"""MAVProxy 1.8.75 against a signed FCS (issue 8): without the key it sees the vehicle but changes nothing, with
``signing key PASSPHRASE`` (the passphrase of the FCS's key file) it fetches the parameters and arms.

Both MAVProxy sessions use the same ground port one after the other, so the FCS reads the unsigned session's
requests before the signed one's: the signed session's parameter values and heartbeat show what the unsigned
requests did (nothing), with no waiting for an absence."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.e2e.conftest import GCS_BASE, SHORT_REALTIME, SIX_FAN, STEP, Launcher
from tests.e2e.mavproxy_harness import MavProxyFactory, mavproxy  # noqa: F401 - the fixture

pytestmark = [pytest.mark.e2e, pytest.mark.realtime, SHORT_REALTIME]  # the plant paced to the wall clock (--speed 1)

PASSPHRASE = "mavproxy-signed-test"
T = 30.0  # seconds: generous bounds for a loaded 2-core machine; the checks are on what arrives, not when
MAV_MODE_FLAG_SAFETY_ARMED = 128


def _key_file(tmp: Path) -> Path:
    path = tmp / "run.key"
    path.write_text(PASSPHRASE + "\n", encoding="ascii")
    os.chmod(path, 0o600)
    return path


def _base_mode(proxy) -> int:  # type: ignore[no-untyped-def]
    found = proxy.poll("status HEARTBEAT", r"HEARTBEAT \{.*base_mode : (\d+)", T)
    return int(found.group(1))


def test_mavproxy_needs_the_key_to_change_anything(launcher: Launcher, instance: int,
                                                   mavproxy: MavProxyFactory) -> None:  # noqa: F811
    key = _key_file(launcher.tmp)
    port = GCS_BASE + STEP * instance
    stranger = mavproxy(port)
    launcher.fcs(instance, SIX_FAN, "--key", str(key))
    launcher.sitl(instance, SIX_FAN, None, "--key", str(key), speed="1")
    stranger.expect(r"Detected vehicle 1:1", 60.0)  # signed telemetry is readable without the key
    stranger.send("param set CA_IMAX 6")
    stranger.send("arm throttle")
    stranger.send("long INJECT_FAILURE 101 1 1 0 0 0 0")
    stranger.expect(r"LINK rejected: .*ground foreign \d+ unsigned [1-9]\d*", T)  # the FCS says it dropped them
    stranger.close()

    owner = mavproxy(port, commands=[f"signing key {PASSPHRASE}"])
    owner.expect(r"Detected vehicle 1:1", 60.0)
    mark = owner.send("param fetch")
    owner.expect(r"Received (\d+) parameters", T, since=mark)
    shown = owner.expect(r"CA_IMAX\s+(\S+)", T, since=owner.send("param show CA_IMAX"))
    assert float(shown.group(1)) == 10.0  # i_max of configs/fcs.toml: the unsigned PARAM_SET changed nothing
    assert not _base_mode(owner) & MAV_MODE_FLAG_SAFETY_ARMED  # the unsigned arm was not obeyed
    fcs_log = (launcher.tmp / "fcs.log").read_text(errors="replace")
    assert "parameter CA_IMAX" not in fcs_log and "ACTUATOR_0_FAILED" not in fcs_log

    mark = owner.send("param set CA_IMAX 6")
    for _ in range(50):  # `param show` prints MAVProxy's copy: ask until the FCS's echo has reached it
        shown = owner.expect(r"CA_IMAX\s+(\S+)", T, since=owner.send("param show CA_IMAX"))
        if float(shown.group(1)) == 6.0:
            break
    assert float(shown.group(1)) == 6.0, owner.output(mark)[-5:]
    mark = owner.send("arm throttle")
    owner.expect(r"COMPONENT_ARM_DISARM: ACCEPTED", T, since=mark)
    owner.expect(r"^ARMED", T, since=mark)
