"""The MAVLink wire: the v2 dialect, endpoints by connection string, and links with stats.

This is the one module of the project that imports pymavlink for live links. pymavlink keeps
its dialect in module globals (``mavutil.mavlink``, chosen by the ``MAVLINK20`` environment
variable at ``set_dialect`` time); we sidestep that by importing the generated v2.0
``ardupilotmega`` module explicitly and giving every link its own ``MAVLink`` objects. We still
set ``MAVLINK20=1`` (the one documented piece of process-wide state) so that code which later
uses ``mavutil`` in the same process also speaks MAVLink 2: the CAMERA_* messages have ids > 255
and do not exist in MAVLink 1.

Why our own transports rather than ``mavutil.mavlink_connection``: on board a link must survive
a peer restarting and garbage on the wire, and stop cleanly. ``mavtcpin`` serves one client and
never notices its EOF, ``mavtcp`` prints on EOF and (with autoreconnect) sleeps inside ``recv``,
and every ``mavfile`` registers itself in a module global. The connection strings are pymavlink's:
``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``udp:HOST:PORT`` (= udpin), ``tcp:HOST:PORT``,
``tcpin:HOST:PORT`` and serial as ``/dev/ttyX[,BAUD]`` or ``serial:/dev/ttyX[:BAUD]``.
Port 0 on udpin/tcpin binds an ephemeral port (see :attr:`Link.local_address`).
"""

from __future__ import annotations

import errno
import logging
import os
import select
import socket
import threading
import time
from dataclasses import dataclass
from typing import Callable, Protocol

os.environ["MAVLINK20"] = "1"  # documented exception to "no hidden global state", see above

from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

if mavlink2.WIRE_PROTOCOL_VERSION != "2.0":  # pragma: no cover - guards a broken install
    raise ImportError(f"pymavlink v20 dialect reports wire protocol {mavlink2.WIRE_PROTOCOL_VERSION!r}, need 2.0")

__all__ = [
    "mavlink2",
    "MAVLinkMessage",
    "MavlinkLinkError",
    "EndpointError",
    "Endpoint",
    "parse_endpoint",
    "LinkStats",
    "Link",
    "new_mavlink",
    "start_links",
    "stop_links",
    "signing_timestamp",
    "SIGNING_EPOCH_UNIX_S",
]

log = logging.getLogger(__name__)

MAVLinkMessage = mavlink2.MAVLink_message
SIGNING_EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01, the MAVLink 2 signing epoch


class MavlinkLinkError(Exception):
    """Root of the MAVLink link errors."""


class EndpointError(MavlinkLinkError):
    """A connection string that cannot be parsed or opened; says which and why."""

    def __init__(self, url: str, reason: str) -> None:
        super().__init__(f"MAVLink endpoint {url!r}: {reason}")
        self.url = url
        self.reason = reason


_KINDS = ("udpin", "udpout", "tcp", "tcpin", "serial")


@dataclass(frozen=True, slots=True)
class Endpoint:
    """A parsed connection string. ``host``/``port`` for sockets, ``device``/``baud`` for serial."""

    url: str
    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 115200

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise EndpointError(self.url, f"kind must be one of {', '.join(_KINDS)}, got {self.kind!r}")
        if self.kind == "serial":
            if not self.device:
                raise EndpointError(self.url, "serial endpoint needs a device path")
            if not 50 <= self.baud <= 20_000_000:
                raise EndpointError(self.url, f"baud must be in [50, 20000000], got {self.baud}")
        else:
            lo = 0 if self.kind in ("udpin", "tcpin") else 1
            if not lo <= self.port <= 65535:
                raise EndpointError(self.url, f"port must be in [{lo}, 65535], got {self.port}")
            if not self.host:
                raise EndpointError(self.url, "missing host")

    @property
    def datagram(self) -> bool:
        return self.kind in ("udpin", "udpout")


def parse_endpoint(url: str) -> Endpoint:
    """Parse a pymavlink-style connection string into an :class:`Endpoint`."""
    text = url.strip()
    if not text:
        raise EndpointError(url, "empty connection string")

    def host_port(rest: str) -> tuple[str, int]:
        host, sep, port = rest.rpartition(":")
        if not sep or not host:
            raise EndpointError(url, "expected HOST:PORT")
        try:
            return host, int(port)
        except ValueError:
            raise EndpointError(url, f"port must be a number, got {port!r}") from None

    prefix, sep, rest = text.partition(":")
    kinds = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcp": "tcp", "tcpin": "tcpin"}
    if sep and prefix in kinds:
        host, port = host_port(rest)
        return Endpoint(url, kinds[prefix], host=host, port=port)
    if sep and prefix == "serial":
        device, baud = rest, 115200
        head, s2, tail = rest.rpartition(":")
        if s2 and tail.isdigit():
            device, baud = head, int(tail)
        return Endpoint(url, "serial", device=device, baud=baud)
    if text.startswith("/") or text.upper().startswith("COM"):
        device, _, baud_text = text.partition(",")
        try:
            baud = int(baud_text) if baud_text else 115200
        except ValueError:
            raise EndpointError(url, f"baud must be a number, got {baud_text!r}") from None
        return Endpoint(url, "serial", device=device, baud=baud)
    raise EndpointError(url, "expected udpin:, udpout:, udp:, tcp:, tcpin:, serial: or a device path")


def signing_timestamp(unix_s: float) -> int:
    """MAVLink 2 signing timestamp (10 µs units since 2015-01-01) for a Unix time."""
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * 100_000))


def new_mavlink(src_system: int, src_component: int) -> "mavlink2.MAVLink":
    """A fresh v2 packer/parser with robust parsing (bad bytes become BAD_DATA, never raise)."""
    mav = mavlink2.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    mav.robust_parsing = True
    return mav


@dataclass(frozen=True, slots=True)
class LinkStats:
    """Counters of one link. Times are on the link's injected clock; ``None`` if never."""

    url: str
    index: int
    connected: bool
    peers: int
    messages_in: int
    messages_out: int
    bytes_in: int
    bytes_out: int
    bad_frames: int
    bad_bytes: int
    unknown_messages: int
    rejected_unsigned: int
    handler_errors: int
    last_heard_s: float | None
    error: str | None = None  # why the transport cannot reach its peer now (e.g. "Connection refused")


# --------------------------------------------------------------------------- transports


class _Transport(Protocol):
    connected: bool
    error: str | None  # the last failure to reach the peer, None once it works again

    def sockets(self) -> list: ...
    def read(self, sock) -> list[tuple[object, bytes]]: ...
    def send(self, data: bytes) -> int: ...
    def maintain(self, now_s: float) -> None: ...
    def close(self) -> None: ...
    def local_address(self) -> tuple[str, int] | None: ...
    def n_peers(self) -> int: ...


_READ_SIZE = 65535
_SEND_TIMEOUT_S = 0.5


def _big_receive_buffer(sock: socket.socket) -> None:
    """Room for bursts (a parameter download, a log replay) while Python parses; the kernel caps it."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    except OSError:
        pass


class _UdpIn:
    """Bound UDP socket; replies to every peer heard within ``peer_timeout_s`` (always the last)."""

    def __init__(self, ep: Endpoint, clock: Callable[[], float], peer_timeout_s: float = 30.0) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        _big_receive_buffer(self._sock)
        self._sock.bind((ep.host, ep.port))
        self._sock.setblocking(False)
        self._clock = clock
        self._peer_timeout_s = peer_timeout_s
        self._peers: dict[tuple[str, int], float] = {}
        self._lock = threading.Lock()
        self.connected = True
        self.error: str | None = None

    def sockets(self) -> list:
        return [self._sock]

    def read(self, sock) -> list[tuple[object, bytes]]:
        try:
            data, addr = self._sock.recvfrom(_READ_SIZE)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError as e:  # ICMP port unreachable from a peer that went away
            if e.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                return []
            raise
        with self._lock:
            self._peers[addr] = self._clock()
        return [(addr, data)]

    def send(self, data: bytes) -> int:
        now = self._clock()
        with self._lock:
            if not self._peers:
                return 0
            last = max(self._peers, key=self._peers.__getitem__)
            targets = [a for a, t in self._peers.items() if a == last or now - t <= self._peer_timeout_s]
            for a in list(self._peers):
                if a not in targets:
                    del self._peers[a]
        n = 0
        for addr in targets:
            try:
                self._sock.sendto(data, addr)
                n += 1
            except OSError:
                pass
        return n

    def maintain(self, now_s: float) -> None:
        pass

    def close(self) -> None:
        self._sock.close()

    def local_address(self) -> tuple[str, int] | None:
        return self._sock.getsockname()

    def n_peers(self) -> int:
        with self._lock:
            return len(self._peers)


class _UdpOut:
    """UDP socket sending to one destination and reading whatever comes back."""

    def __init__(self, ep: Endpoint) -> None:
        self._dest = (socket.gethostbyname(ep.host), ep.port)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        _big_receive_buffer(self._sock)
        self._sock.bind(("0.0.0.0" if ep.host not in ("127.0.0.1", "localhost") else "127.0.0.1", 0))
        self._sock.setblocking(False)
        self.connected = True
        self.error: str | None = None

    def sockets(self) -> list:
        return [self._sock]

    def read(self, sock) -> list[tuple[object, bytes]]:
        try:
            data, addr = self._sock.recvfrom(_READ_SIZE)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError as e:
            if e.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                return []
            raise
        return [(addr, data)]

    def send(self, data: bytes) -> int:
        try:
            self._sock.sendto(data, self._dest)
        except OSError as e:  # no route, interface down: said in the stats, retried on the next send
            self.error = _reason(e)
            return 0
        self.error = None
        return 1

    def maintain(self, now_s: float) -> None:
        pass

    def close(self) -> None:
        self._sock.close()

    def local_address(self) -> tuple[str, int] | None:
        return self._sock.getsockname()

    def n_peers(self) -> int:
        return 1


def _reason(e: OSError) -> str:
    """An OSError as a user reads it: "Connection refused", "timed out", not "[Errno 111] ..."."""
    return e.strerror or str(e) or type(e).__name__


def _tcp_tune(sock: socket.socket) -> None:
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.settimeout(_SEND_TIMEOUT_S)  # reads only happen after select says readable


class _TcpClient:
    """TCP client that reconnects every ``reconnect_s`` while the server is away."""

    def __init__(self, ep: Endpoint, reconnect_s: float = 0.5) -> None:
        self._addr = (ep.host, ep.port)
        self._reconnect_s = reconnect_s
        self._sock: socket.socket | None = None
        self._next_try_s = -float("inf")
        self._lock = threading.Lock()
        self._gen = 0  # bumps on every new connection: parsers are per connection
        self.connected = False
        self.error: str | None = None

    def _connect(self) -> None:
        s = socket.create_connection(self._addr, timeout=0.5)
        _tcp_tune(s)
        with self._lock:
            self._sock = s
            self._gen += 1
            self.connected = True
        if self.error is not None:
            log.warning("tcp link to %s:%d connected", *self._addr)
        self.error = None

    def _failed(self, why: str) -> None:
        """Record why the server is unreachable; warn once per new reason, not every retry."""
        if why != self.error:
            log.warning("tcp link to %s:%d: %s; retrying every %.1f s", *self._addr, why, self._reconnect_s)
        self.error = why

    def _drop(self, why: str | None = None) -> None:
        with self._lock:
            s, self._sock = self._sock, None
            self.connected = False
        if s is not None:
            s.close()
            if why is not None:
                self._failed(why)

    def sockets(self) -> list:
        with self._lock:
            return [self._sock] if self._sock is not None else []

    def read(self, sock) -> list[tuple[object, bytes]]:
        try:
            data = sock.recv(_READ_SIZE)
        except (BlockingIOError, InterruptedError, socket.timeout):
            return []
        except OSError as e:
            self._drop(f"connection lost ({_reason(e)})")
            return []
        if not data:
            self._drop("connection closed by the server")
            return []
        return [(self._gen, data)]

    def send(self, data: bytes) -> int:
        with self._lock:
            s = self._sock
            if s is None:
                return 0
            try:
                s.sendall(data)
                return 1
            except OSError as e:
                why = f"connection lost ({_reason(e)})"
        self._drop(why)  # a partial write leaves the stream unframed: start again
        return 0

    def maintain(self, now_s: float) -> None:
        if self._sock is None and now_s >= self._next_try_s:
            self._next_try_s = now_s + self._reconnect_s
            try:
                self._connect()
            except OSError as e:
                self._failed(_reason(e))

    def close(self) -> None:
        self._drop()

    def local_address(self) -> tuple[str, int] | None:
        with self._lock:
            return self._sock.getsockname() if self._sock is not None else None

    def n_peers(self) -> int:
        return 1 if self.connected else 0


class _TcpServer:
    """Listening TCP socket serving any number of clients; sends go to all of them."""

    def __init__(self, ep: Endpoint) -> None:
        self._listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._listen.bind((ep.host, ep.port))
        self._listen.listen(8)
        self._listen.setblocking(False)
        self._clients: dict[int, socket.socket] = {}
        self._next_id = 0
        self._lock = threading.Lock()
        self.connected = True
        self.error: str | None = None

    def sockets(self) -> list:
        with self._lock:
            return [self._listen, *self._clients.values()]

    def read(self, sock) -> list[tuple[object, bytes]]:
        if sock is self._listen:
            try:
                c, _ = self._listen.accept()
            except OSError:
                return []
            _tcp_tune(c)
            with self._lock:
                self._next_id += 1
                self._clients[self._next_id] = c
            return []
        with self._lock:
            cid = next((k for k, v in self._clients.items() if v is sock), None)
        if cid is None:
            return []
        try:
            data = sock.recv(_READ_SIZE)
        except (BlockingIOError, InterruptedError, socket.timeout):
            return []
        except OSError:
            data = b""
        if not data:
            self._drop(cid)
            return []
        return [(cid, data)]

    def _drop(self, cid: int) -> None:
        with self._lock:
            s = self._clients.pop(cid, None)
        if s is not None:
            s.close()

    def send(self, data: bytes) -> int:
        with self._lock:
            clients = list(self._clients.items())
        n, dead = 0, []
        for cid, s in clients:
            try:
                s.sendall(data)
                n += 1
            except OSError:
                dead.append(cid)
        for cid in dead:
            self._drop(cid)
        return n

    def maintain(self, now_s: float) -> None:
        pass

    def close(self) -> None:
        with self._lock:
            clients, self._clients = list(self._clients.values()), {}
        for s in clients:
            s.close()
        self._listen.close()

    def local_address(self) -> tuple[str, int] | None:
        return self._listen.getsockname()

    def n_peers(self) -> int:
        with self._lock:
            return len(self._clients)


class _Serial:
    """A serial port through pyserial (imported only when a serial endpoint is used)."""

    def __init__(self, ep: Endpoint) -> None:
        try:
            import serial  # type: ignore[import-not-found]
        except ImportError:
            raise EndpointError(ep.url, "serial endpoints need pyserial (pip install pyserial)") from None
        try:
            self._port = serial.Serial(ep.device, ep.baud, timeout=0, write_timeout=_SEND_TIMEOUT_S)
        except (OSError, ValueError, serial.SerialException) as e:
            raise EndpointError(ep.url, str(e)) from None
        self._lock = threading.Lock()
        self.connected = True
        self.error: str | None = None

    def sockets(self) -> list:
        return [self._port]

    def read(self, sock) -> list[tuple[object, bytes]]:
        try:
            data = self._port.read(max(1, self._port.in_waiting))
        except Exception as e:  # pyserial raises its own types for a vanished device
            self.connected = False
            self.error = str(e) or type(e).__name__
            return []
        return [(0, bytes(data))] if data else []

    def send(self, data: bytes) -> int:
        with self._lock:
            try:
                self._port.write(data)
                return 1
            except Exception:
                return 0

    def maintain(self, now_s: float) -> None:
        pass

    def close(self) -> None:
        self._port.close()

    def local_address(self) -> tuple[str, int] | None:
        return None

    def n_peers(self) -> int:
        return 1


def _open_transport(ep: Endpoint, clock: Callable[[], float]) -> _Transport:
    try:
        if ep.kind == "udpin":
            return _UdpIn(ep, clock)
        if ep.kind == "udpout":
            return _UdpOut(ep)
        if ep.kind == "tcp":
            return _TcpClient(ep)
        if ep.kind == "tcpin":
            return _TcpServer(ep)
        return _Serial(ep)
    except OSError as e:
        raise EndpointError(ep.url, e.strerror or str(e)) from None


# --------------------------------------------------------------------------- links

MessageHandler = Callable[["Link", MAVLinkMessage, float], None]


class Link:
    """One endpoint: its transport, a receive thread, v2 packers and parsers, and counters.

    ``on_message(link, msg, rx_s)`` runs on the receive thread for every decoded message.
    With ``signing_key`` set, outgoing messages are signed and incoming ones are checked;
    ``accept_unsigned(msg_id)`` decides which unsigned (or badly signed) messages still pass.
    Garbage is counted, never raised; a handler that raises is counted and logged, because a
    bug in one message's handling must not stop the link. ``tap(direction, index, frame, t_s,
    msg)`` sees the raw bytes of every good frame in (``"in"``) and every frame sent (``"out"``,
    ``msg`` None for forwarded frames): the flight recorder's ``/mavlink/*`` topics.
    """

    def __init__(
        self,
        url: str,
        *,
        index: int,
        src_system: int,
        src_component: int,
        on_message: MessageHandler,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        signing_key: bytes | None = None,
        accept_unsigned: Callable[[int], bool] | None = None,
        tap: Callable[[str, int, bytes, float, object], None] | None = None,
    ) -> None:
        self.endpoint = parse_endpoint(url)
        self._tap = tap
        self.index = index
        self._src = (src_system, src_component)
        self._on_message = on_message
        self._clock = clock
        self._wall_clock = wall_clock
        self._key = signing_key
        self._accept_unsigned = accept_unsigned or (lambda _msg_id: False)
        self._transport: _Transport | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._send_lock = threading.Lock()
        self._packers: dict[tuple[int, int], mavlink2.MAVLink] = {}
        self._parsers: dict[object, mavlink2.MAVLink] = {}
        self._rx_signing = mavlink2.MAVLinkSigning()  # shared by this link's parsers: replay state
        if signing_key is not None:
            self._setup_signing(self._rx_signing)
        self._stats_lock = threading.Lock()
        self._n = dict(messages_in=0, messages_out=0, bytes_in=0, bytes_out=0, bad_frames=0, bad_bytes=0, unknown_messages=0, rejected_unsigned=0, handler_errors=0)
        self._last_heard_s: float | None = None

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Open the endpoint (raises :class:`EndpointError`) and start the receive thread."""
        if self._thread is not None:
            return
        self._transport = _open_transport(self.endpoint, self._clock)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"mavlink-rx[{self.endpoint.url}]", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the receive thread, join it, then close the sockets."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    @property
    def local_address(self) -> tuple[str, int] | None:
        t = self._transport
        return t.local_address() if t is not None else None

    # ------------------------------------------------------------------ sending

    def _setup_signing(self, signing) -> None:
        assert self._key is not None
        signing.secret_key = self._key
        signing.link_id = self.index & 0xFF
        signing.timestamp = signing_timestamp(self._wall_clock())
        signing.sign_outgoing = True
        signing.allow_unsigned_callback = self._unsigned_policy

    def _unsigned_policy(self, _mav, msg_id: int) -> bool:
        ok = bool(self._accept_unsigned(msg_id))
        if not ok:
            self._count(rejected_unsigned=1)
        return ok

    def _packer(self, src: tuple[int, int]) -> "mavlink2.MAVLink":
        mav = self._packers.get(src)
        if mav is None:
            mav = new_mavlink(*src)
            if self._key is not None:
                self._setup_signing(mav.signing)
            self._packers[src] = mav
        return mav

    def send(self, msg: MAVLinkMessage, *, src_system: int | None = None, src_component: int | None = None) -> bool:
        """Pack (and sign) ``msg`` as our component, or as another source id, and write it."""
        src = (self._src[0] if src_system is None else src_system, self._src[1] if src_component is None else src_component)
        with self._send_lock:
            mav = self._packer(src)
            try:
                buf = msg.pack(mav)
            except Exception as e:  # struct range errors: a caller bug, reported not raised on the link thread
                log.warning("cannot pack %s: %s", msg.get_type(), e)
                return False
            mav.seq = (mav.seq + 1) % 256
        return self._write(bytes(buf), msg)

    def send_raw(self, buf: bytes) -> bool:
        """Write already framed bytes (routing forwards frames unchanged, signatures intact)."""
        return self._write(buf, None)

    def _write(self, buf: bytes, msg: MAVLinkMessage | None) -> bool:
        t = self._transport
        if t is None:
            return False
        n = t.send(buf)
        if n:
            self._count(messages_out=1, bytes_out=len(buf))
            self._tapped("out", buf, msg)
        return n > 0

    def _tapped(self, direction: str, buf: bytes, msg: MAVLinkMessage | None, t_s: float | None = None) -> None:
        if self._tap is None:
            return
        try:
            self._tap(direction, self.index, bytes(buf), self._clock() if t_s is None else t_s, msg)
        except Exception:  # recording must never break the link
            log.exception("MAVLink tap failed")

    # ------------------------------------------------------------------ receiving

    def _count(self, **kw: int) -> None:
        with self._stats_lock:
            for k, v in kw.items():
                self._n[k] += v

    def stats(self) -> LinkStats:
        t = self._transport
        with self._stats_lock:
            return LinkStats(
                url=self.endpoint.url,
                index=self.index,
                connected=bool(t is not None and t.connected),
                peers=t.n_peers() if t is not None else 0,
                last_heard_s=self._last_heard_s,
                error=t.error if t is not None else None,
                **self._n,
            )

    def _parser(self, key: object) -> "mavlink2.MAVLink":
        p = self._parsers.get(key)
        if p is None:
            if len(self._parsers) > 64:  # peers come and go (UDP ports, TCP reconnects)
                self._parsers.clear()
            p = new_mavlink(*self._src)
            p.signing = self._rx_signing
            self._parsers[key] = p
        return p

    def _feed(self, key: object, data: bytes) -> None:
        rx_s = self._clock()
        self._count(bytes_in=len(data))
        parser = self._parser(key)
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # pymavlink's parser has corners that still raise; the bytes are bad
            self._count(bad_frames=1, bad_bytes=parser.buf_len())
            self._parsers.pop(key, None)
            return
        if self.endpoint.datagram and parser.buf_len() > 0:
            # A datagram holds whole frames: leftovers are a truncated frame, not a prefix of
            # the next datagram, so drop them rather than let them swallow good frames.
            self._count(bad_frames=1, bad_bytes=parser.buf_len())
            self._parsers.pop(key, None)
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                reason = str(getattr(m, "reason", ""))
                if not reason.startswith("Invalid signature"):
                    self._count(bad_frames=1, bad_bytes=len(m.data))
                continue
            if isinstance(m, mavlink2.MAVLink_unknown):
                # An id outside the dialect has no CRC_EXTRA, so pymavlink cannot check its CRC:
                # random bytes pass as "unknown" messages. Count them, never act on or forward them.
                self._count(unknown_messages=1)
                continue
            with self._stats_lock:
                self._n["messages_in"] += 1
                self._last_heard_s = rx_s
            self._tapped("in", m.get_msgbuf(), m, rx_s)
            try:
                self._on_message(self, m, rx_s)
            except Exception:
                self._count(handler_errors=1)
                log.exception("handler failed on %s from link %s", m.get_type(), self.endpoint.url)

    def _run(self) -> None:
        t = self._transport
        assert t is not None
        while not self._stop.is_set():
            try:
                t.maintain(self._clock())
                socks = t.sockets()
                if not socks:
                    self._stop.wait(0.05)
                    continue
                readable, _, _ = select.select(socks, [], [], 0.1)
                for s in readable:
                    for key, data in t.read(s):
                        self._feed(key, data)
            except (OSError, ValueError) as e:  # a socket closed under us; keep the link alive
                if self._stop.is_set():
                    break
                log.debug("link %s: %s", self.endpoint.url, e)
                self._stop.wait(0.05)


def start_links(links: "list[Link] | tuple[Link, ...]") -> None:
    """Open and start every link, or none: on a failure the ones already started are stopped
    and the error (e.g. EndpointError) propagates."""
    started: list[Link] = []
    try:
        for link in links:
            link.start()
            started.append(link)
    except Exception:
        stop_links(started)
        raise


def stop_links(links: "list[Link] | tuple[Link, ...]") -> None:
    for link in links:
        link.stop()
