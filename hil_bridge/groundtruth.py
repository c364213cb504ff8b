"""Per-step ground truth as CSV, one line per physics step (and the autopilot's position estimate beside it).

Rows are written out every `flush_rows` rows and at exit: a killed run keeps every row but at most
the last flush_rows - 1 (the bridge's default 12 is 50 ms at 240 Hz; 1 writes every row out, one
write call a step, which costs lockstep about 5% of its speed). A row cut by a kill is skipped by the
reader.

The file is bounded: once it holds `max_bytes` it is renamed FILE.1 (replacing an older FILE.1) and a
fresh FILE with the header begins, so the two hold the latest rows and at most twice the cap on disk
(the bridge's default cap is 50 MB: about 18 simulated minutes at 240 Hz, 2.8 MB a minute).
"""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import TextIO

import numpy as np

from companion.core.state import FloatArray
from hil_bridge.autopilot import OffboardSetpoint
from hil_bridge.body import RigidState

COLUMNS = ["t_s", "x_m", "y_m", "z_m", "qw", "qx", "qy", "qz", "vx_mps", "vy_mps", "vz_mps",
           "w1_rad_s", "w2_rad_s", "w3_rad_s", "w4_rad_s", "mode", "armed", "sp_kind", "sp_x_m", "sp_y_m",
           "sp_z_m", "sp_vx_mps", "sp_vy_mps", "sp_vz_mps", "sp_p_rad_s", "sp_q_rad_s", "sp_r_rad_s", "sp_thrust",
           "est_x_m", "est_y_m", "est_z_m", "contact"]


_NAN3 = [float("nan")] * 3
_STATE = ",".join(["%.6f"] * 11 + ["%.2f"] * 4) + ","                # t, pose, velocity, rotor speeds
_COMMAND = ",".join(["%s", "%d", "%s"] + ["%.4f"] * 10) + ","          # mode, armed, the setpoint in force
_NAN4 = [float("nan")] * 4
_EST = "%.6f,%.6f,%.6f,"                                               # the autopilot's position estimate


class GroundTruthLog:
    def __init__(self, path: str | Path, flush_rows: int = 1, max_bytes: int = 50_000_000) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.flush_rows = max(1, int(flush_rows))
        self.max_bytes = max(1, int(max_bytes))
        self.rotations = 0
        self._pending: list[str] = []                # rows since the last flush
        self._f: TextIO = self._start()
        self._command: tuple[str, bool, OffboardSetpoint | None, str] | None = None   # (mode, armed, sp, text)

    def write(self, st: RigidState, rotor_speed: FloatArray | list[float], mode: str, armed: bool,
              sp: OffboardSetpoint | None, contact: str, est_m: tuple[float, float, float] | None = None) -> None:
        """One step's row: the truth, the command in force, the autopilot's position estimate (est_m; None: the
        truth, an autopilot flying without estimate error) and what the vehicle touches."""
        c = self._command
        if c is None or c[2] is not sp or c[0] != mode or c[1] != armed:   # it changes at the setpoint rate
            pos = sp.pos_m.tolist() if sp is not None and sp.pos_m is not None else _NAN3
            vel = sp.vel_mps.tolist() if sp is not None and sp.vel_mps is not None else _NAN3
            rates = ([*np.asarray(sp.rates_rad_s, dtype=np.float64).tolist(),
                      sp.thrust if sp.thrust is not None else float("nan")]
                     if sp is not None and sp.rates_rad_s is not None else _NAN4)      # body FLU rates, thrust 0-1
            text = _COMMAND % (mode, int(armed), "" if sp is None else sp.kind, *pos, *vel, *rates)
            c = self._command = (mode, armed, sp, text)
        row = (_STATE % (st.t_s, *st.pos_f, *st.quat_f, *st.vel_f, *rotor_speed) + c[3]
               + _EST % (est_m or st.pos_f) + contact + "\n")
        rows = self._pending
        rows.append(row)                             # one write call per flush, not per row
        self._bytes += len(row)                      # ASCII: characters are bytes
        if self._bytes >= self.max_bytes:
            self._rotate()
        elif len(rows) >= self.flush_rows:
            self._write_out()

    def _write_out(self) -> None:
        if self._pending:
            self._f.write("".join(self._pending))
            self._pending.clear()
        self._f.flush()

    def _start(self) -> TextIO:
        """A new file holding the header (written out at once)."""
        f = self.path.open("w", newline="", buffering=1 << 20)   # flushed by hand in write()
        header = ",".join(COLUMNS) + "\n"
        f.write(header)
        f.flush()
        self._bytes = len(header)
        return f

    def _rotate(self) -> None:
        self._write_out()
        self._f.close()
        os.replace(self.path, self.path.with_name(self.path.name + ".1"))
        self._f = self._start()
        self.rotations += 1

    def close(self) -> None:
        self._write_out()
        self._f.close()


def read_ground_truth(path: str | Path) -> dict[str, FloatArray]:
    """Numeric columns of a ground-truth file as arrays (t_s, x_m, ..., armed); rows cut by a kill are skipped."""
    with Path(path).open() as f:
        rows = list(csv.reader(f))
    head, body = rows[0], [r for r in rows[1:] if len(r) == len(COLUMNS)]
    out: dict[str, FloatArray] = {}
    for j, name in enumerate(head):
        if name in ("mode", "sp_kind", "contact"):
            continue
        out[name] = np.array([float(r[j]) if r[j] else np.nan for r in body])
    out["contact"] = np.array([r[head.index("contact")] != "" for r in body], dtype=np.float64)
    return out
