"""``vtol-gcs station``: a long-lived ground station for one instance, serving the other vtol-gcs commands.

It holds the ground link (:class:`ground.link.GroundLink`: HEARTBEAT at 1 Hz once the FCS is heard, a tlog with
``--tlog``, mode 0600 on a signed link), shows the live status view when stdin is a terminal (else it runs
headless and prints one line per event), warns when the FCS goes silent, reports no plant or a stale state
(:class:`ground.operations.FlightWatch`, with ``--timeout``) or when its heartbeats fail the signature check, and
serves every other vtol-gcs command on a local socket (:mod:`ground.station_socket`): a command started while the
station runs is sent there and run by the station on its own link, its output streamed back as it is written,
with the exit code it has as a one-shot. So the FCS keeps hearing a ground station after each command exits (no
ground-loss hold). ``status``, ``record`` and ``acm run`` (which watches its flight to its end) run beside the
other commands; those run one at a time, as they would one after another from a terminal. Ctrl-C or SIGTERM stops the station and removes its socket.

Each command's output is routed by thread: ``sys.stdout`` and ``sys.stderr`` are replaced, while the station
serves, by writers that send what a command thread writes to its client and pass everything else through.
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
import threading
import time
from pathlib import Path
from typing import Callable, TextIO

from ground.link import GroundLink
from ground.operations import FlightWatch, state_stale, status_snapshot
from ground.ports import ground_port
from ground.station_socket import LineReader, ProtocolError, Request, Server, bind_server, check_dir, \
    parse_request, send_line, socket_path
from ground.tlog import TlogWriter
from plumbing.dialect import mavlink2
from plumbing.exits import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE

TICK_S = 0.2
"""The station's loop period (watch, warnings; headless)."""
VIEW_PERIOD_S = 0.5
"""The live view's refresh period on a terminal."""
STOP_GRACE_S = 3.0
"""On stop, how long the commands being served get to end (each is interrupted as by Ctrl-C)."""
EVENTS_SHOWN = 6
BESIDE = frozenset({"status", "acm"})
"""Commands that run beside the others (and ``record``): the live view, and ``acm run``, which watches its flight
to the end (its upload refuses to start while another command queues setpoints: SP_QUEUED)."""

Parse = Callable[[list[str]], "argparse.Namespace | int"]
RunCommand = Callable[[argparse.Namespace, GroundLink], int]


class _Routed:
    """``sys.stdout`` / ``sys.stderr`` while the station serves: a command thread's writes go to its client (the
    thread's sink), every other thread's to the station's own stream."""

    def __init__(self, real: TextIO, name: str, local: threading.local) -> None:
        self._real = real
        self._name = name
        self._local = local

    def write(self, text: str) -> int:
        sink = getattr(self._local, "sink", None)
        if sink is None:
            return self._real.write(text)
        sink(self._name, text)
        return len(text)

    def flush(self) -> None:
        if getattr(self._local, "sink", None) is None:
            self._real.flush()

    def isatty(self) -> bool:
        return getattr(self._local, "sink", None) is None and self._real.isatty()

    def __getattr__(self, name: str) -> object:
        return getattr(self._real, name)


class _Client:
    """One connection: its writer (``{"stream", "text"}`` lines) and its Ctrl-C, which reaches the command as a
    KeyboardInterrupt at its next write (as Ctrl-C ends a one-shot: "interrupted", exit 130)."""

    def __init__(self, conn: object) -> None:
        self.conn = conn
        self.reader = LineReader(conn)
        self.cancel = threading.Event()
        self._lock = threading.Lock()
        self._interrupt_taken = False

    def write(self, stream: str, text: str) -> None:
        if self.cancel.is_set() and not self._interrupt_taken:
            self._interrupt_taken = True
            raise KeyboardInterrupt
        with self._lock:
            send_line(self.conn, {"stream": stream, "text": text})

    def take_interrupt(self) -> bool:
        """Whether the client asked to stop; the command handles it itself (no KeyboardInterrupt then)."""
        if self.cancel.is_set():
            self._interrupt_taken = True
            return True
        return False

    def finish(self, code: int) -> None:
        with self._lock:
            send_line(self.conn, {"exit": code})

    def watch(self) -> None:
        """Until the client sends its interrupt or goes away (both cancel the command)."""
        try:
            while True:
                message = self.reader.next()
                if message is None or message.get("interrupt") is True:
                    break
        except (OSError, ProtocolError):
            pass
        self.cancel.set()


class Station:
    """The station's loop, its socket server and the commands it serves (see the module docstring).

    Parameters
    ----------
    link
        The started ground link.
    server
        The bound local socket (:func:`ground.station_socket.bind_server`).
    parse
        ``vtol-gcs``'s argument parsing (an exit code on bad usage, after printing the reason).
    run_command
        Runs parsed arguments on a link and returns the exit code, as the one-shot command does.
    timeout_s
        FCS silence, clock standstill or STATE_STALE longer than this is warned about.
    view
        Redraw the live status view (a terminal) instead of printing one line per event.
    out
        Where the station itself writes.
    """

    def __init__(self, link: GroundLink, server: Server, *, parse: Parse, run_command: RunCommand, timeout_s: float,
                 view: bool, out: TextIO) -> None:
        self.link = link
        self.server = server
        self._parse = parse
        self._run_command = run_command
        self._timeout_s = timeout_s
        self._view = view
        self._out = out
        self._local = threading.local()
        self._exclusive = threading.Lock()  # commands other than BESIDE and record run one at a time
        self._stopping = threading.Event()
        self._clients: set[_Client] = set()
        self._threads: list[threading.Thread] = []
        self._clients_lock = threading.Lock()
        self._events: collections.deque[str] = collections.deque(maxlen=EVENTS_SHOWN)
        self.served = 0
        self._lost: str | None = None
        self._heard = False
        self._key_warned = False
        self._silence_warned = False
        self._started_s = time.monotonic()
        self._watch = FlightWatch(timeout_s, self._started_s)

    # ------------------------------------------------------------------ the loop
    def serve(self) -> None:
        """Serve until Ctrl-C / SIGTERM (KeyboardInterrupt) or :meth:`stop`; then stop the commands being served."""
        saved = sys.stdout, sys.stderr
        self._route()
        acceptor = threading.Thread(target=self._accept_loop, name="station-accept", daemon=True)
        try:
            acceptor.start()
            next_view_s = 0.0
            while not self._stopping.is_set():
                self.link.raise_if_failed()
                self.check()
                if self._view and time.monotonic() >= next_view_s:
                    next_view_s = time.monotonic() + VIEW_PERIOD_S
                    self._draw()
                self._stopping.wait(TICK_S)
        except KeyboardInterrupt:
            pass
        finally:
            self._stopping.set()
            self._stop_clients()
            acceptor.join(timeout=STOP_GRACE_S)
            if isinstance(sys.stdout, _Routed) and isinstance(sys.stderr, _Routed):
                sys.stdout, sys.stderr = saved
        self.say(f"stopped after serving {self.served} commands")

    def _route(self) -> None:
        """Route ``sys.stdout`` / ``sys.stderr`` by thread (again, if something, e.g. a test's capture, has
        replaced them since)."""
        with self._clients_lock:
            if not isinstance(sys.stdout, _Routed):
                sys.stdout = _Routed(sys.stdout, "out", self._local)
            if not isinstance(sys.stderr, _Routed):
                sys.stderr = _Routed(sys.stderr, "err", self._local)

    def stop(self) -> None:
        """Make :meth:`serve` return (from another thread)."""
        self._stopping.set()

    def say(self, text: str) -> None:
        """One event line: printed when headless, kept for the live view on a terminal."""
        if self._view:
            self._events.append(f"{time.strftime('%H:%M:%S')} {text}")
            return
        self._out.write(f"station: {text}\n")
        self._out.flush()

    def check(self, now_s: float | None = None) -> None:
        """Report what changed: the FCS heard, heartbeats failing the signature check, the FCS silent, no plant or
        a stale state (once each time it starts, and when it ends)."""
        now_s = time.monotonic() if now_s is None else now_s
        link = self.link
        hb = link.fcs_heartbeat
        if hb is None:
            problem = link.key_problem()
            if problem is not None and not self._key_warned:
                self._key_warned = True
                self.say(f"warning: {problem}")
            elif problem is None and not self._silence_warned and now_s - self._started_s > self._timeout_s:
                self._silence_warned = True
                self.say(f"warning: no FCS heartbeat on {link.address} for {now_s - self._started_s:.0f} s (waiting)")
            return
        if not self._heard:
            self._heard = True
            where = link.fcs_address
            self.say(f"FCS heard at {where[0]}:{where[1]}" if where else "FCS heard")
        stale = state_stale(link)
        armed = bool(hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        if not armed:  # a disarmed FCS's clock may stand (lockstep): only silence and staleness count then
            self._watch = FlightWatch(self._timeout_s, now_s)
        lost = self._watch.check(now_s, link.fcs_silent_s, link.fcs_time_s, stale)
        if lost is None and stale and not armed:
            lost = "the FCS reports STATE_STALE (no usable state from the plant)"
        if lost is not None and self._lost is None:
            self.say(f"warning: {lost}")
        elif lost is None and self._lost is not None:
            self.say("the FCS is heard again with a running clock and a usable state")
        self._lost = lost

    def _draw(self) -> None:
        header = (f"vtol-gcs station: ground link {self.link.address}, commands on {self.server.path}, "
                  f"{self.served} served")
        lines = [header, status_snapshot(self.link)]
        if self._lost is not None:
            lines.append(f"WARNING: {self._lost}")
        lines.extend(self._events)
        self._out.write("\x1b[2J\x1b[H" + "\n".join(lines) + "\n(Ctrl-C to stop the station)\n")
        self._out.flush()

    # ------------------------------------------------------------------ serving
    def _accept_loop(self) -> None:
        sock = self.server.sock
        sock.settimeout(TICK_S)
        while not self._stopping.is_set():
            try:
                conn, _ = sock.accept()
            except TimeoutError:
                continue
            except OSError:
                if self._stopping.is_set():
                    return
                raise
            conn.settimeout(None)
            thread = threading.Thread(target=self._handle, args=(conn,), name="station-client", daemon=True)
            with self._clients_lock:  # started before it is listed: _stop_clients joins only started threads
                if self._stopping.is_set():  # accepted after _stop_clients took its list: not served, not left
                    conn.close()
                    return
                self._threads = [t for t in self._threads if t.is_alive()]
                thread.start()
                self._threads.append(thread)

    def _stop_clients(self) -> None:
        with self._clients_lock:
            clients, threads = list(self._clients), list(self._threads)
        for client in clients:
            client.cancel.set()
        deadline = time.monotonic() + STOP_GRACE_S
        for thread in threads:
            thread.join(timeout=max(deadline - time.monotonic(), 0.0))

    def _handle(self, conn: object) -> None:
        client = _Client(conn)
        with conn:
            try:
                message = client.reader.next()
                request = parse_request(message if message is not None else {})
            except (OSError, ProtocolError) as exc:
                try:
                    client.write("err", f"error: bad request to the station: {exc}\n")
                    client.finish(EXIT_USAGE)
                except OSError:
                    pass
                return
            with self._clients_lock:
                self._clients.add(client)
            threading.Thread(target=client.watch, name="station-client-watch", daemon=True).start()
            code: int | None = None
            self._route()
            self._local.sink = client.write
            try:
                code = self._execute(request, client)
            except KeyboardInterrupt:  # the client's Ctrl-C landed outside the command's own handling
                code = EXIT_INTERRUPTED
            except OSError:
                code = None  # the client went away
            finally:
                self._local.sink = None
                with self._clients_lock:
                    self._clients.discard(client)
            with self._clients_lock:
                self.served += 1
            self.say(f"served `vtol-gcs {' '.join(request.argv)}`: "
                     + ("client gone" if code is None else f"exit {code}"))
            if code is not None:
                try:
                    client.finish(code)
                except OSError:
                    pass

    def _execute(self, request: Request, client: _Client) -> int:
        args = self._parse(request.argv)
        if isinstance(args, int):
            return args
        if args.command == "station":
            print(f"error: a station already serves this ground link ({self.server.path})", file=sys.stderr)
            return EXIT_FAILED
        _absolute_paths(args, request.cwd)
        if args.command == "record":
            return self._record(args, client)
        if args.command in BESIDE:
            return self._run_command(args, self.link)
        with self._exclusive:
            return self._run_command(args, self.link)

    def _record(self, args: argparse.Namespace, client: _Client) -> int:
        """``record FILE``: the station's link recorded to FILE as well, until ``--duration-s``, the client's
        Ctrl-C or the station's stop; the same lines as the one-shot ``record``."""
        try:
            writer = TlogWriter(args.file)
        except OSError as exc:
            print(f"error: cannot record to {args.file}: {exc.strerror or exc}", file=sys.stderr)
            return EXIT_FAILED
        before = self.link.stats
        self.link.add_tap(writer)
        try:
            print(f"recording {self.link.address} to {args.file} (Ctrl-C to stop)")
            start = time.monotonic()
            while args.duration_s is None or time.monotonic() - start < args.duration_s:
                if client.take_interrupt() or self._stopping.is_set():
                    break
                client.cancel.wait(TICK_S)
        finally:
            self.link.remove_tap(writer)
            writer.close()
        after = self.link.stats
        print(f"{args.file}: {writer.records} records, {after.packets_received - before.packets_received} packets "
              f"received, {after.lost_packets - before.lost_packets} lost (sequence gaps), "
              f"{after.bad_datagrams - before.bad_datagrams} bad datagrams")
        return EXIT_OK


def _absolute_paths(args: argparse.Namespace, cwd: Path) -> None:
    """The client's relative paths made absolute against its working directory (the station's differs)."""
    if args.command == "record" and not args.file.is_absolute():
        args.file = cwd / args.file
    if args.command == "acm":
        candidate = Path(args.acm)
        if not candidate.is_absolute() and (candidate.suffix or len(candidate.parts) > 1
                                            or (cwd / candidate).is_file()):
            args.acm = os.fspath(cwd / candidate)


def run_station(args: argparse.Namespace, *, key: bytes | None, parse: Parse, run_command: RunCommand) -> int:
    """``vtol-gcs station``: the station on the instance's ground link until Ctrl-C / SIGTERM (exit 0).

    Raises
    ------
    ground.station_socket.StationError
        The socket's directory is not private, or a station already serves this ground port.
    ground.link_messages.LinkError
        The ground port cannot be bound (another ground station listens there).
    """
    port = args.port if args.port is not None else ground_port(args.sitl_instance)
    path = socket_path(port)
    check_dir(path.parent, create=True)  # before the link: a directory that is not private is refused first
    out = sys.stdout
    with GroundLink(instance=args.sitl_instance, port=args.port, tlog_path=args.tlog, key=key) as link:
        server = bind_server(path)
        try:
            station = Station(link, server, parse=parse, run_command=run_command, timeout_s=args.timeout,
                              view=not args.headless and sys.stdin is not None and sys.stdin.isatty(), out=out)
            signed = "signed" if key is not None else "NOT signed: no --key"
            station.say(f"ground link {link.address} ({signed}); vtol-gcs commands for it now go through {path}"
                        + (" (replaced a stale socket left by a station that was killed)" if server.replaced else "")
                        + (f"; recording {args.tlog}" if args.tlog is not None else ""))
            station.serve()
        finally:
            server.close()
    return EXIT_OK
