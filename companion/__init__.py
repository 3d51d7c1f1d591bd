"""The onboard companion process: sources, MAVLink link, telemetry, CLI, app loop."""
