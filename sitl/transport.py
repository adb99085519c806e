"""The plant's datagram transports on the simulation link: a plain non-blocking UDP socket
(:class:`UdpTransport`) and one that drops a seeded fraction of the datagrams each way (:class:`LossyTransport`,
``--sim-loss``)."""

from __future__ import annotations

import errno
import random
import select
import socket
import time
from typing import Protocol

from plumbing.busy_poll import BusyPoll

MAX_DATAGRAM = 65535


class SupportsFileno(Protocol):
    """Anything ``select`` can wait on."""

    def fileno(self) -> int: ...


class Transport(Protocol):
    """One datagram socket of the simulation link (:class:`UdpTransport`; tests plug in their own).

    ``peer`` is where datagrams go and the only address datagrams are taken from (None: a ``udpin``
    transport that has not heard anyone yet).
    """

    peer: tuple[str, int] | None

    def send(self, data: bytes) -> None: ...

    def receive(self) -> tuple[bytes, tuple[str, int]] | None: ...

    def wait(self, timeout_s: float) -> bool: ...

    def close(self) -> None: ...


class UdpTransport:
    """A plain non-blocking UDP socket: ``udpout:HOST:PORT`` sends there (and hears the answers),
    ``udpin:HOST:PORT`` binds there and answers the peer pinned by :class:`PlantEndpoint`.

    Raises
    ------
    OSError
        The socket cannot be opened (e.g. ``udpin`` on a port in use), naming the URL.
    ValueError
        A URL that is not ``udpout:``, ``udpin:`` or ``udp:`` HOST:PORT.
    """

    def __init__(self, url: str, spin_s: float = 0.0, wake: SupportsFileno | None = None) -> None:
        self.busy = BusyPoll(spin_s)  # lockstep: busy-poll this long in wait() before blocking (WIR-15, WIR-25)
        self._wake = wake  # wait() also ends when this is readable (a stop request: plumbing/stop_event.py)
        parts = url.split(":")
        if len(parts) != 3 or parts[0] not in ("udpout", "udpin", "udp") or not parts[2].isdigit():
            raise ValueError(f"connection URL must be udpout:HOST:PORT or udpin:HOST:PORT, got {url!r}")
        address = (parts[1], int(parts[2]))
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setblocking(False)
            if parts[0] == "udpout":
                self._sock.bind(("127.0.0.1" if parts[1] in ("127.0.0.1", "localhost") else "0.0.0.0", 0))
                self.peer: tuple[str, int] | None = (socket.gethostbyname(parts[1]), address[1])
            else:
                self._sock.bind(address)
                self.peer = None
        except OSError as exc:
            self._sock.close()
            raise OSError(f"cannot open {url}: {exc.strerror or exc}") from exc
        self.send_errors = 0

    def _readable(self) -> list[socket.socket]:
        return select.select([self._sock], [], [], 0.0)[0]

    def fileno(self) -> int:
        """The socket's descriptor."""
        return self._sock.fileno()

    def send(self, data: bytes) -> None:
        """One datagram to the peer (dropped when there is none yet; a refused send is counted, never fatal)."""
        if self.peer is None:
            return
        try:
            self._sock.sendto(data, self.peer)
        except OSError:
            self.send_errors += 1

    def receive(self) -> tuple[bytes, tuple[str, int]] | None:
        """The next datagram and its source address, None when nothing is waiting."""
        while True:
            try:
                return self._sock.recvfrom(MAX_DATAGRAM)
            except BlockingIOError:
                return None
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue  # ICMP from an earlier send: not a datagram
                return None

    def wait(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for a datagram; whether one is waiting. With a busy-poll window, poll
        without blocking for up to that long first (a blocked process costs its peer a wake-up per datagram)."""
        timeout_s = max(timeout_s, 0.0)
        if self.busy.window_s > 0.0:
            start_s = time.perf_counter()
            if self.busy.spin(self._readable, timeout_s):
                return True
            timeout_s = max(0.0, timeout_s - (time.perf_counter() - start_s))
        waited = [self._sock] if self._wake is None else [self._sock, self._wake]
        readable, _, _ = select.select(waited, [], [], timeout_s)
        return self._sock in readable

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()


class LossyTransport:
    """``--sim-loss P --loss-seed N``: drops a seeded fraction P of the datagrams in both directions.

    The draws come from one ``random.Random(seed)`` in the order datagrams are sent and received, so a run's
    losses are reproducible as far as the order of events is.
    """

    def __init__(self, inner: Transport, loss: float, seed: int) -> None:
        if not 0.0 <= loss < 1.0:
            raise ValueError(f"loss fraction must be in [0, 1), got {loss!r}")
        self._inner = inner
        self._loss = loss
        self._rng = random.Random(seed)
        self.dropped_out = 0
        self.dropped_in = 0

    @property
    def peer(self) -> tuple[str, int] | None:
        """The inner transport's peer."""
        return self._inner.peer

    @peer.setter
    def peer(self, value: tuple[str, int] | None) -> None:
        self._inner.peer = value

    @property
    def busy(self) -> BusyPoll | None:
        """The wrapped transport's busy-poll window (its counters go to ``--stats``)."""
        return getattr(self._inner, "busy", None)

    def send(self, data: bytes) -> None:
        """Send, unless this datagram is drawn lost."""
        if self._rng.random() < self._loss:
            self.dropped_out += 1
            return
        self._inner.send(data)

    def receive(self) -> tuple[bytes, tuple[str, int]] | None:
        """The next datagram not drawn lost."""
        while True:
            got = self._inner.receive()
            if got is None or self._rng.random() >= self._loss:
                return got
            self.dropped_in += 1

    def wait(self, timeout_s: float) -> bool:
        """The inner transport's wait."""
        return self._inner.wait(timeout_s)

    def close(self) -> None:
        """Close the inner transport."""
        self._inner.close()
