"""The companion's MAVLink side: a camera with tracking (camera protocol v2) on one or more links.

``dialect`` is the wire (the v2 dialect, endpoints, links and their counters); ``camera`` is the
camera component. Importing this package puts pymavlink in MAVLink 2 mode (see ``dialect``).
"""

from companion.mavlink.dialect import EndpointError, Endpoint, Link, LinkStats, MavlinkLinkError, mavlink2, parse_endpoint
from companion.mavlink.camera import (
    AttitudeTelemetry,
    AutopilotStatus,
    CameraCommand,
    CameraLinkConfig,
    CommandOrigin,
    GimbalTelemetry,
    LinkState,
    LinkStateChange,
    MavlinkCamera,
    PositionTelemetry,
    SigningConfig,
    SigningKeyError,
    StopTrackingCommand,
    SystemTimeTelemetry,
    TargetState,
    TargetStatus,
    Telemetry,
    TrackingMode,
    TrackPointCommand,
    TrackRectangleCommand,
)

__all__ = [
    "mavlink2",
    "MavlinkLinkError",
    "EndpointError",
    "Endpoint",
    "parse_endpoint",
    "Link",
    "LinkStats",
    "MavlinkCamera",
    "CameraLinkConfig",
    "SigningConfig",
    "SigningKeyError",
    "CommandOrigin",
    "TrackPointCommand",
    "TrackRectangleCommand",
    "StopTrackingCommand",
    "CameraCommand",
    "TargetState",
    "TrackingMode",
    "TargetStatus",
    "AttitudeTelemetry",
    "PositionTelemetry",
    "GimbalTelemetry",
    "SystemTimeTelemetry",
    "LinkState",
    "LinkStateChange",
    "Telemetry",
    "AutopilotStatus",
]
