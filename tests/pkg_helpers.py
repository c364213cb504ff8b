"""Build the wheel as a fresh clone would: from the checkout's tracked files (symlinks kept)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def tracked_copy(dest: Path) -> Path:
    """The checkout's tracked files (symlinks kept) under `dest`; uncommitted edits to them included."""
    r = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True)
    for name in r.stdout.decode().split("\0"):
        src, dst = ROOT / name, dest / name
        if not name or not (src.exists() or src.is_symlink()):
            continue
        dst.parent.mkdir(parents=True, exist_ok=True)
        if src.is_symlink():
            os.symlink(os.readlink(src), dst)
        else:
            shutil.copy2(src, dst)
    return dest


def build_wheel(tmp: Path) -> Path:
    """The package's wheel, built with setuptools' backend (no network, no build isolation) under `tmp`."""
    src = tracked_copy(tmp / "src")
    out = tmp / "dist"
    build = f"from setuptools import build_meta as b; print(b.build_wheel({str(out)!r}))"
    r = subprocess.run([sys.executable, "-c", build], cwd=src, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return out / r.stdout.strip().splitlines()[-1]
