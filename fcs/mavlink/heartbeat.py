"""The FCS's HEARTBEAT, and the first ones, sent as soon as the process starts (before the heavy imports).

:func:`heartbeat_values` is the one definition of the FCS's HEARTBEAT fields (the telemetry's 1 Hz stream uses it
too). :class:`BootHeartbeat` is what ``python -m fcs`` does first (``fcs/__main__.py``): from the command line it
reads only where the links are and how they are signed (``--instance``, ``--sim``, ``--gcs``, ``--key``), opens
the ground link (:func:`fcs.mavlink.addresses.open_udp`, with a codec of :mod:`plumbing.wire`) and sends a HEARTBEAT with
system_status MAV_STATE_BOOT at once, then every second from a thread, while the configuration, the control code
and the compiled kernels load. The FCS then takes the open socket and its codec over (:meth:`BootHeartbeat.take`):
the ground station has pinned that address, and the sequence numbers and signing timestamps go on. A ground
station waits for a HEARTBEAT that is not MAV_STATE_BOOT before it talks to the FCS (``ground.link``).

Anything unusual (a bad option, an unreadable key, a port that cannot be opened, a ``udpin`` ground link with no
peer yet) sends nothing: the normal start-up then reports it as before. docs/decisions/wire.md WIR-9.
"""

from __future__ import annotations

import argparse
import logging
import socket
import threading
from dataclasses import dataclass

from fcs.mavlink.addresses import LinkError, gcs_url, open_udp, parse_url, sim_url
from plumbing.dialect import mavlink2
from plumbing.keys import KeyFileError, load_key
from plumbing.wire import Codec

__all__ = ["heartbeat_values", "BootHeartbeat", "OpenedLink", "FCS_SYSID", "FCS_COMPID"]

LOGGER = logging.getLogger(__name__)

FCS_SYSID = 1
FCS_COMPID = mavlink2.MAV_COMP_ID_AUTOPILOT1  # 1
MAVLINK_VERSION = 3  # HEARTBEAT.mavlink_version (pymavlink's default)
BOOT_HEARTBEAT_PERIOD_S = 1.0


def heartbeat_values(mode: int, armed: bool, system_status: int | None = None) -> tuple[int, ...]:
    """HEARTBEAT fields (constructor order): VTOL tiltrotor, generic autopilot, custom_mode = FCS mode;
    ``system_status`` ACTIVE when armed, else STANDBY, unless given (MAV_STATE_BOOT while the process starts)."""
    base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if armed:
        base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    if system_status is None:
        system_status = mavlink2.MAV_STATE_ACTIVE if armed else mavlink2.MAV_STATE_STANDBY
    return (mavlink2.MAV_TYPE_VTOL_TILTROTOR, mavlink2.MAV_AUTOPILOT_GENERIC, base, int(mode), system_status,
            MAVLINK_VERSION)


@dataclass(frozen=True)
class OpenedLink:
    """An open UDP endpoint with the codec that has sent on it (taken over by
    :class:`fcs.mavlink.endpoint.MavSocket`)."""

    url: str
    key: bytes | None
    sock: socket.socket
    peer: tuple[str, int] | None
    codec: Codec


def _boot_options(argv: list[str]) -> argparse.Namespace:
    """The link options of ``vtol-fcs`` (the rest ignored; the full parser checks everything later)."""
    p = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    p.add_argument("--instance", type=int, default=0)
    p.add_argument("--sim", default=None)
    p.add_argument("--gcs", default=None)
    p.add_argument("--key", default=None)
    args, _ = p.parse_known_args(argv)
    return args


class BootHeartbeat:
    """HEARTBEATs (MAV_STATE_BOOT) on the ground link from the first moment of the process (module docstring).

    The simulation port is probed first (bound and released): an FCS whose instance is taken by another one
    announces nothing, and fails at its normal start as before. It is not kept bound: a plant heard before the
    FCS's loop runs would change what the start-up looks like to the ground (docs/decisions/wire.md WIR-9).

    Parameters
    ----------
    gcs
        The open ground link and its codec.
    mode
        custom_mode of the HEARTBEAT (the FCS's mode at start).
    period_s
        Wall seconds between two start-up HEARTBEATs.
    """

    def __init__(self, gcs: OpenedLink, mode: int = 0, period_s: float = BOOT_HEARTBEAT_PERIOD_S) -> None:
        self.gcs: OpenedLink | None = gcs
        self.sent = 0
        self._values = heartbeat_values(mode, False, mavlink2.MAV_STATE_BOOT)
        self._period_s = period_s
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._repeat, name="fcs-boot-heartbeat", daemon=True)

    @classmethod
    def start(cls, argv: list[str]) -> BootHeartbeat | None:
        """Open the ground link named by ``argv`` and send the first HEARTBEAT now; None when that is not possible
        (nothing sent, nothing left open)."""
        try:
            args = _boot_options(argv)
            url = args.gcs if args.gcs is not None else gcs_url(args.instance)
            gcs_spec = parse_url(url)
            sim_spec = parse_url(args.sim if args.sim is not None else sim_url(args.instance))
            key = load_key(args.key) if args.key is not None else None
            if gcs_spec.listen:
                return None  # no peer to tell before one talks
            if sim_spec.listen:
                open_udp(sim_spec)[0].close()  # the instance is free (raises when another FCS holds it)
            sock, peer = open_udp(gcs_spec)
        except (LinkError, KeyFileError, OSError, ValueError, SystemExit):
            return None
        boot = cls(OpenedLink(url, key, sock, peer, Codec(FCS_SYSID, FCS_COMPID, key=key)))
        boot._send()
        boot._thread.start()
        return boot

    def _send(self) -> None:
        with self._lock:
            link = self.gcs
            if self._stop.is_set() or link is None:
                return
            frame = link.codec.encode_values(mavlink2.MAVLink_heartbeat_message, self._values)
            try:
                link.sock.sendto(frame, link.peer)
                self.sent += 1
            except OSError as exc:  # nobody listening yet (ICMP): the next one may be heard
                LOGGER.debug("start-up HEARTBEAT not sent: %s", exc)

    def _repeat(self) -> None:
        while not self._stop.wait(self._period_s):
            self._send()

    def take(self, url: str, key: bytes | None) -> OpenedLink | None:
        """Stop the start-up HEARTBEATs; the ground link when it is the one for ``url`` and ``key`` (now the
        caller's), else None (and the link is closed)."""
        self._halt()
        link, self.gcs = self.gcs, None
        if link is not None and (link.url, link.key) != (url, key):
            link.sock.close()
            return None
        return link

    def stop(self) -> None:
        """Stop the start-up HEARTBEATs and close the ground link unless it was taken (idempotent)."""
        self._halt()
        link, self.gcs = self.gcs, None
        if link is not None:
            link.sock.close()

    def _halt(self) -> None:
        with self._lock:
            self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
