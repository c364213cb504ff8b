"""Fuzz the service and the bridge with 100,000+ hostile MAVLink datagrams each; report crashes and rate.

    python bench/fuzz.py [--frames 100000] [--seed 1] [--json FILE]

The generators and targets are tests/fuzz_helpers.py's (tests/test_fuzz.py runs a few thousand in the
suite): random bytes, typed-random frames of the handled types and of any type, truncated and
bit-flipped frames (CRC broken or fixed), MAVLink 1, several frames to a datagram. Targets: the service
(the real link's datagram decoding, VehicleView.handle, the tick on a FakeLink), the bridge's offboard
link and its ground-station link (over loopback, the simulation stepping). A crash is an exception that
escaped, or an error the service's tick loop had to catch.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.fuzz_helpers import FuzzResult, fuzz_bridge, fuzz_service


def run(frames: int, seed: int) -> dict[str, Any]:
    out: dict[str, Any] = {"frames_per_target": frames, "seed": seed, "targets": {}}
    with tempfile.TemporaryDirectory(prefix="companion-fuzz-") as tmp:
        targets = {"service": lambda: fuzz_service(frames, seed, Path(tmp)),
                   "bridge-offboard": lambda: fuzz_bridge(frames, seed + 1),
                   "bridge-gcs": lambda: fuzz_bridge(frames, seed + 2, profile="gcs")}
        for name, fn in targets.items():
            t0 = time.perf_counter()
            r: FuzzResult = fn()
            dt = time.perf_counter() - t0
            out["targets"][name] = {"frames": r.frames, "crashes": r.crashes, "first_crash": r.first_crash,
                                    "nonfinite_setpoints": r.nonfinite_setpoints, "setpoints_seen": r.setpoints,
                                    "seconds": round(dt, 2), "frames_per_s": round(r.frames / dt), "state": r.sizes}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json")
    args = ap.parse_args()
    out = run(args.frames, args.seed)
    for name, r in out["targets"].items():
        print(f"{name}: {r['frames']} frames, {r['crashes']} crashes, {r['nonfinite_setpoints']} non-finite "
              f"setpoints ({r['setpoints_seen']} seen), {r['frames_per_s']} frames/s; state {r['state']}")
        if r["first_crash"]:
            print(f"  first crash: {r['first_crash']}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    sys.exit(1 if any(r["crashes"] or r["nonfinite_setpoints"] for r in out["targets"].values()) else 0)


if __name__ == "__main__":
    main()
