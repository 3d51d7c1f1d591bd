"""A simulated autopilot that looks like ArduPilot SITL on the wire, for tests and the demo.

It flies a scenario's flight script on its own clock and streams HEARTBEAT (quadrotor,
ArduPilotMega), ATTITUDE, GLOBAL_POSITION_INT and SYSTEM_TIME per link, at rates a
MAV_CMD_SET_MESSAGE_INTERVAL on that link changes (as ArduPilot's per-channel streams do), or
the legacy REQUEST_DATA_STREAM that MAVProxy and QGC send (ArduPilot's grouping: EXTRA1 holds
ATTITUDE, POSITION holds GLOBAL_POSITION_INT, EXTRA3 SYSTEM_TIME; ALL every stream).
When the scenario's camera sits on a stabilised gimbal, a gimbal device (component
MAV_COMP_ID_GIMBAL) streams GIMBAL_DEVICE_ATTITUDE_STATUS too: the mount's angles with yaw in
the vehicle frame, roll and pitch relative to the horizon, which is what the simulator renders. It
answers TIMESYNC requests with its boot clock in nanoseconds and ACKs commands addressed to it.

Between its links it routes like ArduPilot's ``MAVLink_routing``: it learns on which link each
(system, component) was heard; a broadcast goes to every other link it has heard anything on, a
message for (sys, 0) to every link where that system was seen, a message for (sys, comp) to the
link where that component was seen. Frames are forwarded byte for byte, so signatures survive.
So a ground station on one link reaches a camera on another.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np

from companion.mavlink.dialect import EndpointError, Link, LinkStats, MAVLinkMessage, mavlink2 as M, start_links, stop_links
from sitl.flight import FlightScript, body_rates, uav_state
from tracking.geometry import geodetic_from_ned

__all__ = ["VehicleConfig", "SimVehicle", "route", "is_for", "message_targets", "attitude_message", "global_position_message", "gimbal_status_message",
           "data_stream_intervals",
           "run_vehicle", "main"]

ID_HEARTBEAT = M.MAVLINK_MSG_ID_HEARTBEAT
ID_ATTITUDE = M.MAVLINK_MSG_ID_ATTITUDE
ID_GPI = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
ID_SYSTEM_TIME = M.MAVLINK_MSG_ID_SYSTEM_TIME
ID_GIMBAL = M.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS
GIMBAL_COMPID = M.MAV_COMP_ID_GIMBAL
_MIN_INTERVAL_S = 0.0025  # 400 Hz: ArduPilot's ceiling too
_DATA_STREAMS = {  # REQUEST_DATA_STREAM groups, as ArduPilot assigns our streams to them
    M.MAV_DATA_STREAM_EXTRA1: (ID_ATTITUDE,),
    M.MAV_DATA_STREAM_POSITION: (ID_GPI,),
    M.MAV_DATA_STREAM_EXTRA3: (ID_SYSTEM_TIME,),
}


def data_stream_intervals(stream_id: int, rate_hz: int, start: bool) -> dict[int, float | None]:
    """Message intervals a REQUEST_DATA_STREAM sets (None: off); {} for groups we do not stream. Pure."""
    if stream_id == M.MAV_DATA_STREAM_ALL:
        ids = tuple(i for group in _DATA_STREAMS.values() for i in group)
    else:
        ids = _DATA_STREAMS.get(stream_id, ())
    iv = max(1.0 / rate_hz, _MIN_INTERVAL_S) if start and rate_hz > 0 else None
    return {i: iv for i in ids}


@dataclass(frozen=True, slots=True)
class VehicleConfig:
    """Identity and default stream rates (Hz); ``speedup`` runs flight and boot clock faster.

    ``boot_ms_at_start`` None takes the scenario's, so the wire matches ``companion sim export``'s
    tlog; ``loop`` replays the flight when it ends (positions jump once per loop).
    """

    sysid: int = 1
    compid: int = M.MAV_COMP_ID_AUTOPILOT1
    heartbeat_hz: float = 1.0
    attitude_hz: float = 25.0
    position_hz: float = 10.0
    system_time_hz: float = 1.0
    gimbal_hz: float = 25.0  # only with a stabilised mount
    speedup: float = 1.0
    boot_ms_at_start: int | None = None
    loop: bool = True

    def __post_init__(self) -> None:
        for name in ("sysid", "compid"):
            v = getattr(self, name)
            if not 1 <= v <= 255:
                raise ValueError(f"VehicleConfig.{name} must be in [1, 255], got {v}")
        for name in ("heartbeat_hz", "attitude_hz", "position_hz", "system_time_hz", "gimbal_hz"):
            v = getattr(self, name)
            if not 0 <= v <= 400:
                raise ValueError(f"VehicleConfig.{name} must be in [0, 400] (0 = off), got {v}")
        if not 0.01 <= self.speedup <= 100:
            raise ValueError(f"VehicleConfig.speedup must be in [0.01, 100], got {self.speedup}")
        if self.boot_ms_at_start is not None and not 0 <= self.boot_ms_at_start < 2**31:
            raise ValueError(f"VehicleConfig.boot_ms_at_start must be in [0, 2^31), got {self.boot_ms_at_start}")

    def default_intervals(self, gimbal: bool = False) -> dict[int, float | None]:
        def iv(hz: float) -> float | None:
            return 1.0 / hz if hz > 0 else None

        out = {ID_HEARTBEAT: iv(self.heartbeat_hz), ID_ATTITUDE: iv(self.attitude_hz), ID_GPI: iv(self.position_hz), ID_SYSTEM_TIME: iv(self.system_time_hz)}
        if gimbal:
            out[ID_GIMBAL] = iv(self.gimbal_hz)
        return out


# --------------------------------------------------------------------------- pure: routing


def message_targets(msg: MAVLinkMessage) -> tuple[int, int]:
    """(target_system, target_component) of a message; (0, 0) when it has none (broadcast)."""
    return int(getattr(msg, "target_system", 0) or 0), int(getattr(msg, "target_component", 0) or 0)


def route(routes: Mapping[tuple[int, int], int], in_link: int, target_system: int, target_component: int) -> frozenset[int]:
    """Links a message from ``in_link`` must be forwarded to, ArduPilot style. Pure."""
    if target_system == 0:
        out = set(routes.values())
    elif target_component == 0:
        out = {link for (s, _), link in routes.items() if s == target_system}
    else:
        link = routes.get((target_system, target_component))
        out = {link} if link is not None else set()
    out.discard(in_link)
    return frozenset(out)


def is_for(own_sysid: int, own_compid: int, target_system: int, target_component: int) -> bool:
    """Whether the vehicle itself handles a message with these targets."""
    return target_system == 0 or (target_system == own_sysid and target_component in (0, own_compid))


# --------------------------------------------------------------------------- pure: telemetry


def attitude_message(flight: FlightScript, t_s: float, boot_ms: int) -> MAVLinkMessage:
    s = uav_state(flight, t_s)
    p, q, r = body_rates(flight, t_s)
    return M.MAVLink_attitude_message(boot_ms & 0xFFFFFFFF, s.roll_rad, s.pitch_rad, s.yaw_rad, float(p), float(q), float(r))


def gimbal_status_message(flight: FlightScript, boot_ms: int) -> MAVLinkMessage:
    """GIMBAL_DEVICE_ATTITUDE_STATUS of a stabilised mount: its angles as a quaternion, roll and
    pitch relative to the horizon and yaw relative to the vehicle's heading (flag
    YAW_IN_VEHICLE_FRAME), rates zero (the gimbal holds the mount angles exactly)."""
    from companion.telemetry import quaternion_from_euler

    m = flight.mount
    q = quaternion_from_euler(math.radians(m.roll_deg), math.radians(m.pitch_deg), math.radians(m.yaw_deg))
    flags = M.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | M.GIMBAL_DEVICE_FLAGS_PITCH_LOCK | M.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
    return M.MAVLink_gimbal_device_attitude_status_message(0, 0, boot_ms & 0xFFFFFFFF, flags, [float(v) for v in q], 0.0, 0.0, 0.0, 0)


def global_position_message(scenario, t_s: float, boot_ms: int, dt_s: float = 0.05) -> MAVLinkMessage:
    """GLOBAL_POSITION_INT from the flight: flat-earth lat/lon, AMSL and relative altitude, NED
    velocity by central difference, heading = yaw (what ArduPilot reports for a copter)."""
    s = uav_state(scenario.flight, t_s)
    n, e, d = s.position_ned_m
    v = (uav_state(scenario.flight, t_s + dt_s).position_ned_m - uav_state(scenario.flight, t_s - dt_s).position_ned_m) / (2 * dt_s)
    lat, lon = geodetic_from_ned(n, e, scenario.lat0_deg, scenario.lon0_deg)
    alt_rel_m = -float(d)
    hdg_cdeg = int(round(math.degrees(s.yaw_rad) % 360.0 * 100)) % 36000
    return M.MAVLink_global_position_int_message(
        boot_ms & 0xFFFFFFFF,
        int(round(float(lat) * 1e7)),
        int(round(float(lon) * 1e7)),
        int(round((scenario.ground_amsl_m + alt_rel_m) * 1000)),
        int(round(alt_rel_m * 1000)),
        int(np.clip(round(v[0] * 100), -32768, 32767)),
        int(np.clip(round(v[1] * 100), -32768, 32767)),
        int(np.clip(round(v[2] * 100), -32768, 32767)),
        hdg_cdeg,
    )


# --------------------------------------------------------------------------- the vehicle


class SimVehicle:
    """The simulated autopilot on one or more endpoints. ``start``/``stop`` or a ``with`` block."""

    def __init__(self, scenario, urls: Sequence[str], config: VehicleConfig = VehicleConfig(), *, clock: Callable[[], float] = time.monotonic) -> None:
        if not urls:
            raise ValueError("SimVehicle: need at least one MAVLink endpoint")
        self.scenario = scenario
        self.config = config
        self._clock = clock
        self._boot0_ms = scenario.boot_ms_at_start if config.boot_ms_at_start is None else config.boot_ms_at_start
        self._links = [
            Link(url, index=i, src_system=config.sysid, src_component=config.compid, on_message=self._on_message, clock=clock)
            for i, url in enumerate(urls)
        ]
        self._lock = threading.Lock()
        self._routes: dict[tuple[int, int], int] = {}
        self._gimbal = bool(scenario.flight.mount.stabilised)
        self._intervals = [config.default_intervals(self._gimbal) for _ in self._links]
        self._next_due: dict[tuple[int, int], float] = {}
        self._t0_s = clock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ clocks

    def elapsed_s(self, now_s: float | None = None) -> float:
        """Simulated seconds since start (speedup applied)."""
        return max(0.0, ((self._clock() if now_s is None else now_s) - self._t0_s) * self.config.speedup)

    def flight_time_s(self, elapsed_s: float) -> float:
        d = self.scenario.duration_s
        return elapsed_s % d if self.config.loop and d > 0 else elapsed_s

    def boot_ms(self, now_s: float | None = None) -> int:
        return int(self._boot0_ms + self.elapsed_s(now_s) * 1000)

    def boot_offset_s(self) -> float:
        """Boot clock minus our clock at speedup 1: what a TIMESYNC estimate should find."""
        return self._boot0_ms / 1000.0 - self._t0_s

    def flight_time_at_boot_ms(self, boot_ms: int) -> float:
        """The flight time a message stamped ``boot_ms`` describes (to check telemetry)."""
        return self.flight_time_s((boot_ms - self._boot0_ms) / 1000.0)

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> "SimVehicle":
        if self._thread is not None:
            return self
        start_links(self._links)
        self._t0_s = self._clock()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="sim-vehicle", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        stop_links(self._links)

    def __enter__(self) -> "SimVehicle":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def link_stats(self) -> tuple[LinkStats, ...]:
        return tuple(link.stats() for link in self._links)

    def local_addresses(self) -> tuple[tuple[str, int] | None, ...]:
        return tuple(link.local_address for link in self._links)

    def routes(self) -> dict[tuple[int, int], int]:
        with self._lock:
            return dict(self._routes)

    # ------------------------------------------------------------------ receive side

    def _on_message(self, link: Link, msg: MAVLinkMessage, rx_s: float) -> None:
        cfg = self.config
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (cfg.sysid, cfg.compid):
            return  # our own frame came back: a loop in the network, do not amplify it
        ts, tc = message_targets(msg)
        with self._lock:
            self._routes[src] = link.index
            out = route(self._routes, link.index, ts, tc)
        raw = msg.get_msgbuf()
        if raw:
            for i in out:
                self._links[i].send_raw(bytes(raw))
        if not is_for(cfg.sysid, cfg.compid, ts, tc):
            return
        mtype = msg.get_type()
        if mtype == "REQUEST_DATA_STREAM" and ts == cfg.sysid:
            with self._lock:
                for msg_id, iv in data_stream_intervals(int(msg.req_stream_id), int(msg.req_message_rate), bool(msg.start_stop)).items():
                    self._intervals[link.index][msg_id] = iv
                    self._next_due.pop((link.index, msg_id), None)
        elif mtype == "TIMESYNC" and msg.tc1 == 0:
            link.send(M.MAVLink_timesync_message(self.boot_ms(rx_s) * 1_000_000, msg.ts1))
        elif mtype in ("COMMAND_LONG", "COMMAND_INT") and ts == cfg.sysid:
            self._handle_command(link, msg, rx_s)

    def _handle_command(self, link: Link, msg: MAVLinkMessage, rx_s: float) -> None:
        p1, p2 = float(msg.param1), float(msg.param2)
        result = M.MAV_RESULT_UNSUPPORTED
        reply: MAVLinkMessage | None = None
        streams = self.config.default_intervals(self._gimbal)
        if msg.command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id = int(p1) if math.isfinite(p1) else -1
            if msg_id not in streams or not math.isfinite(p2) or (p2 < 0 and p2 != -1):
                result = M.MAV_RESULT_DENIED
            else:
                iv = None if p2 == -1 else (streams[msg_id] if p2 == 0 else max(p2 / 1e6, _MIN_INTERVAL_S))
                with self._lock:
                    self._intervals[link.index][msg_id] = iv
                    self._next_due.pop((link.index, msg_id), None)
                result = M.MAV_RESULT_ACCEPTED
        elif msg.command == M.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(p1) if math.isfinite(p1) else -1
            if msg_id in streams:
                result, reply = M.MAV_RESULT_ACCEPTED, self._stream_message(msg_id, rx_s)
            else:
                result = M.MAV_RESULT_DENIED
        link.send(M.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
        if reply is not None:
            link.send(reply, **({"src_component": GIMBAL_COMPID} if reply.get_msgId() == ID_GIMBAL else {}))

    # ------------------------------------------------------------------ streams

    def _stream_message(self, msg_id: int, now_s: float) -> MAVLinkMessage:
        el = self.elapsed_s(now_s)
        boot = int(self._boot0_ms + el * 1000)
        el = (boot - self._boot0_ms) / 1000.0  # sample exactly at the stamped millisecond
        t = self.flight_time_s(el)
        if msg_id == ID_HEARTBEAT:
            return M.MAVLink_heartbeat_message(
                M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED | M.MAV_MODE_FLAG_STABILIZE_ENABLED,
                5, M.MAV_STATE_ACTIVE, 3,  # custom_mode 5 = LOITER
            )
        if msg_id == ID_ATTITUDE:
            return attitude_message(self.scenario.flight, t, boot)
        if msg_id == ID_GPI:
            return global_position_message(self.scenario, t, boot)
        if msg_id == ID_SYSTEM_TIME:
            return M.MAVLink_system_time_message(int(round((self.scenario.start_unix_s + el) * 1e6)), boot & 0xFFFFFFFF)
        if msg_id == ID_GIMBAL:
            return gimbal_status_message(self.scenario.flight, boot)
        raise ValueError(f"not a vehicle stream: {msg_id}")

    def _tick(self, now_s: float) -> None:
        with self._lock:
            plan: list[tuple[int, int]] = []
            for li, intervals in enumerate(self._intervals):
                for msg_id, iv in intervals.items():
                    if iv is None:
                        continue
                    key = (li, msg_id)
                    nxt = self._next_due.get(key)
                    if nxt is None or now_s >= nxt:
                        self._next_due[key] = now_s + iv if nxt is None or now_s - nxt > iv else nxt + iv
                        plan.append(key)
        built: dict[int, MAVLinkMessage] = {}
        for li, msg_id in plan:
            if msg_id not in built:
                built[msg_id] = self._stream_message(msg_id, now_s)
            if msg_id == ID_GIMBAL:  # from the gimbal device, a component of this vehicle
                self._links[li].send(built[msg_id], src_component=GIMBAL_COMPID)
            else:
                self._links[li].send(built[msg_id])

    def _run(self) -> None:
        while not self._stop.wait(0.002):
            self._tick(self._clock())


def run_vehicle(scenario, urls: Sequence[str], stop_event: threading.Event, clock: Callable[[], float] = time.monotonic, config: VehicleConfig | None = None) -> None:
    """Run the simulated autopilot until ``stop_event`` is set (opening errors raise EndpointError)."""
    with SimVehicle(scenario, urls, config or VehicleConfig(), clock=clock):
        stop_event.wait()


def main(argv: Sequence[str] | None = None) -> int:
    """``SCENARIO --mavlink URL [--mavlink URL ...] [--seed N] [--sysid N] [--speedup X]``."""
    from sitl.scenarios import build, names

    p = argparse.ArgumentParser(
        prog="companion sim vehicle",
        description="A simulated ArduPilot vehicle flying a scenario: streams ATTITUDE, GLOBAL_POSITION_INT, "
        "SYSTEM_TIME and HEARTBEAT, answers TIMESYNC and commands, and routes between its links.",
    )
    p.add_argument("scenario", choices=names(), metavar="SCENARIO", help=f"one of: {', '.join(names())}")
    p.add_argument("--mavlink", action="append", required=True, metavar="URL", help="endpoint (udpin:, udpout:, tcp:, tcpin:, serial); repeat for more links")
    p.add_argument("--seed", type=int, default=0, help="scenario seed (default 0)")
    p.add_argument("--sysid", type=int, default=1, help="MAVLink system id of the vehicle (default 1)")
    p.add_argument("--speedup", type=float, default=1.0, help="simulation speed relative to real time (default 1)")
    try:
        args = p.parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0)
    try:
        config = VehicleConfig(sysid=args.sysid, speedup=args.speedup)
        scenario = build(args.scenario, seed=args.seed)
    except ValueError as e:
        print(f"companion sim vehicle: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()
    try:
        with SimVehicle(scenario, args.mavlink, config):
            print(f"vehicle {config.sysid} flying {scenario.name} (seed {scenario.seed}) on {', '.join(args.mavlink)}; Ctrl-C stops", flush=True)
            try:
                while not stop.wait(1.0):
                    pass
            except KeyboardInterrupt:
                return 130
    except EndpointError as e:
        print(f"companion sim vehicle: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"companion sim vehicle: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
