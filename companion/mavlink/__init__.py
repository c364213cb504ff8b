"""The MAVLink side of the service: the link (pymavlink off the event loop) and the autopilot dialects."""
