"""A pymavlink ground station for the socket tests: a reader thread keeps every message heard."""

from __future__ import annotations

import socket
import statistics
import threading
import time
from typing import Callable

from companion.mavlink.dialect import mavlink2 as M
from pymavlink import mavutil  # after companion.mavlink, which puts pymavlink in v2 mode


def free_port() -> int:
    """A port on 127.0.0.1 nothing listens on (bound and released): for peers that are not there yet."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def median_gap(times: list[float]) -> float:
    """The median gap between successive ``times`` (send stamps or arrivals, any unit): a
    stream's interval. A sender stalled past an interval skips a sample (one long gap), a
    stalled reader drains a burst (short ones); neither moves the median unless it hits most of
    the window, while a count of messages over a window drops with each skip."""
    t = sorted(times)
    assert len(t) >= 5, len(t)
    return statistics.median(b - a for a, b in zip(t, t[1:]))


class Gcs:
    def __init__(self, url: str, sysid: int = 255, compid: int = 190, key: bytes | None = None, heartbeat: bool = True) -> None:
        self.conn = mavutil.mavlink_connection(url, dialect="ardupilotmega", source_system=sysid, source_component=compid)
        assert self.conn.WIRE_PROTOCOL_VERSION == "2.0"
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=lambda _mav, _id: True, link_id=7)
        self.msgs: list[tuple[float, object]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()
        if heartbeat:  # routers (our vehicle, ArduPilot) forward to a link only once it is heard
            self.heartbeat()

    def _read(self) -> None:
        while not self._stop.is_set():
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            if m is not None and m.get_type() != "BAD_DATA":
                with self._lock:
                    self.msgs.append((time.monotonic(), m))

    def heartbeat(self) -> None:
        self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

    def send(self, msg) -> None:
        self.conn.mav.send(msg)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.conn.close()

    def mark(self) -> int:
        with self._lock:
            return len(self.msgs)

    def since(self, mark: int, mtype: str | None = None, src: tuple[int, int] | None = None) -> list[tuple[float, object]]:
        """``(arrival time, message)`` pairs heard since ``mark``, of a type and from a source."""
        with self._lock:
            out = self.msgs[mark:]
        return [(t, m) for t, m in out if (mtype is None or m.get_type() == mtype)
                and (src is None or (m.get_srcSystem(), m.get_srcComponent()) == src)]

    def messages(self, mark: int, mtype: str | None = None, src: tuple[int, int] | None = None) -> list:
        return [m for _, m in self.since(mark, mtype, src)]

    def wait(self, pred: Callable[[object], bool], timeout_s: float = 2.0, mark: int = 0):
        end, i = time.monotonic() + timeout_s, mark
        while time.monotonic() < end:
            with self._lock:
                new = self.msgs[i:]
            i += len(new)
            for _, m in new:
                if pred(m):
                    return m
            time.sleep(0.01)
        return None

    def command(self, target: tuple[int, int], command: int, *params: float, timeout_s: float = 2.0):
        """Send COMMAND_LONG and return its COMMAND_ACK (None when none came); 0 in ``target``
        is a wildcard, as in MAVLink addressing."""
        p = list(params) + [0.0] * (7 - len(params))
        mark = self.mark()
        self.send(M.MAVLink_command_long_message(target[0], target[1], command, 0, *p))
        return self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command
                         and target[0] in (0, m.get_srcSystem()) and target[1] in (0, m.get_srcComponent()), timeout_s, mark)
