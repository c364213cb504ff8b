"""Eclipse Zenoh: telemetry out (state, obstacles, setpoint, scores, status); goal and range image in."""
