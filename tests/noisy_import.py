"""Writes to fds 1 and 2 from below Python when imported, as PyBullet's banner does (tests/test_launch.py)."""

import os

os.write(1, b"noisy on fd 1\n")
os.write(2, b"noisy on fd 2\n")
