"""Where the FCS's links are: pymavlink-style UDP URLs, those of instance N (its ports: :mod:`plumbing.ports`), and
opening one UDP endpoint.

Kept apart from :mod:`fcs.mavlink.endpoint` (and free of numpy and the control code) so that the start-up HEARTBEAT
(:mod:`fcs.mavlink.heartbeat`) can open the ground link before the heavy imports.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass

from plumbing.ports import InstancePorts, instance_ports

__all__ = ["LinkError", "UrlSpec", "parse_url", "sim_url", "gcs_url", "open_udp"]


class LinkError(ValueError):
    """A bad connection URL or instance number."""


@dataclass(frozen=True)
class UrlSpec:
    """``udpin:HOST:PORT`` (bind and answer whoever talks) or ``udpout:HOST:PORT`` (send there)."""

    listen: bool
    host: str
    port: int


def parse_url(url: str) -> UrlSpec:
    """Parse a pymavlink-style UDP URL (``udpin:``, ``udp:`` = udpin, ``udpout:``)."""
    parts = url.split(":")
    if len(parts) != 3 or parts[0] not in ("udpin", "udp", "udpout"):
        raise LinkError(f"URL must be udpin:HOST:PORT or udpout:HOST:PORT (got {url!r})")
    try:
        port = int(parts[2])
    except ValueError:
        raise LinkError(f"URL port must be an integer (got {url!r})") from None
    if not 0 < port < 65536 or not parts[1]:
        raise LinkError(f"URL needs a host and a port in 1..65535 (got {url!r})")
    return UrlSpec(parts[0] != "udpout", parts[1], port)


def _ports(instance: int) -> InstancePorts:
    try:
        return instance_ports(instance)
    except ValueError as exc:
        raise LinkError(str(exc)) from None


def sim_url(instance: int) -> str:
    """The simulation link of instance N: ``udpin:127.0.0.1:14560 + 20 N``."""
    return f"udpin:127.0.0.1:{_ports(instance).sim}"


def gcs_url(instance: int) -> str:
    """The ground link of instance N: ``udpout:127.0.0.1:14550 + 20 N``."""
    return f"udpout:127.0.0.1:{_ports(instance).ground}"


def open_udp(spec: UrlSpec) -> tuple[socket.socket, tuple[str, int] | None]:
    """A non-blocking UDP socket for ``spec`` and its peer: ``udpin`` binds HOST:PORT (no peer until one talks),
    ``udpout`` binds an ephemeral port (on 127.0.0.1 for a local peer) and sends to HOST:PORT.

    Raises
    ------
    OSError
        The socket cannot be bound (e.g. the port is in use) or the host is unknown.
    """
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    try:
        if spec.listen:
            sock.bind((spec.host, spec.port))
            return sock, None
        sock.bind(("0.0.0.0" if spec.host not in ("127.0.0.1", "localhost") else "127.0.0.1", 0))
        return sock, (socket.gethostbyname(spec.host), spec.port)
    except OSError:
        sock.close()
        raise
