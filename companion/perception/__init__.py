"""Rangefinder messages -> world-frame points -> obstacles with radii -> tracks with velocities."""
