"""`hil-bridge` ports as PX4 SITL numbers them, a port clash named in one line, and the bounded ground truth."""

from __future__ import annotations

import socket
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as hs

from hil_bridge.bridge import Bridge
from hil_bridge.cli import build_parser, config_from_args
from hil_bridge.config import DEFAULT_LINKS, BridgeConfig, ConfigError, load_config
from hil_bridge.groundtruth import GroundTruthLog, read_ground_truth
from hil_bridge.mavlink_link import LinkConfig
from hil_bridge.ports import PortError, with_ports
from tests.bridge_helpers import Client, free_port

pytestmark = pytest.mark.slow     # SITL and client tests: `pytest -m "not slow"` is the quick loop


def _ports(argv: list[str]) -> dict[str, tuple[int, int]]:
    cfg = config_from_args(build_parser().parse_args(argv))
    return {lk.name: (lk.local_port, lk.remote_port) for lk in cfg.links}


def test_instance_follows_px4_sitl() -> None:
    default = {lk.name: (lk.local_port, lk.remote_port) for lk in DEFAULT_LINKS}
    assert _ports([]) == default == _ports(["--instance", "0"])
    assert _ports(["--instance", "3"]) == {"offboard": (14583, 14543), "gcs": (18573, 14550)}
    # from instance 10 on PX4 sends offboard to 14549, so as not to reach the ground station's 14550
    assert _ports(["--instance", "12"]) == {"offboard": (14592, 14549), "gcs": (18582, 14550)}
    assert _ports(["--instance", "2", "--offboard-port", "15000", "--gcs-port", "15001"]) == {
        "offboard": (14582, 15000), "gcs": (18572, 15001)}


@given(hs.integers(min_value=0, max_value=2000))
def test_an_instance_shifts_every_local_port_by_n_and_keeps_them_apart(n: int) -> None:
    links = {lk.name: lk for lk in with_ports(DEFAULT_LINKS, instance=n)}
    assert links["offboard"].local_port == 14580 + n and links["gcs"].local_port == 18570 + n
    assert links["offboard"].remote_port == 14540 + min(n, 9) != links["gcs"].remote_port == 14550


@pytest.mark.parametrize(("argv", "words"), [
    (["--instance", "-1"], ["--instance -1", "0 or more"]),
    (["--instance", "60000"], ["local_port=74580", "1-65535"]),
    (["--gcs-port", "70000"], ["remote_port=70000"]),
])
def test_bad_port_options_name_the_option_or_the_field(argv: list[str], words: list[str]) -> None:
    with pytest.raises(PortError) as e:
        config_from_args(build_parser().parse_args(argv))
    assert all(w in str(e.value) for w in words), str(e.value)


def test_a_port_option_for_a_link_the_config_lacks_is_refused(tmp_path: Path) -> None:
    cfg = tmp_path / "one.toml"
    cfg.write_text(f'[[link]]\nname = "offboard"\nlocal_port = {free_port()}\nremote_port = {free_port()}\n')
    with pytest.raises(PortError, match="--gcs-port 15001: there is no link named 'gcs'"):
        config_from_args(build_parser().parse_args(["--config", str(cfg), "--gcs-port", "15001"]))


def _config(tmp_path: Path, local: int, remote: int) -> Path:
    cfg = tmp_path / "bridge.toml"
    cfg.write_text(f'scenario = "single-static"\nground_truth = "{tmp_path}/gt.csv"\n'
                   f'[[link]]\nname = "offboard"\nlocal_port = {local}\nremote_port = {remote}\n')
    return cfg


def test_a_port_in_use_is_one_line_naming_it_and_a_nonzero_exit(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "hil_bridge", "--config", str(_config(tmp_path, port, free_port()))],
                           capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and f"127.0.0.1:{port}" in lines[0] and "offboard link" in lines[0], r.stderr
    assert "Traceback" not in r.stderr + r.stdout


def test_a_port_taken_between_the_check_and_the_bind_is_named_too() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        links = (LinkConfig("offboard", free_port(), free_port()), LinkConfig("gcs", port, free_port(), profile="gcs"))
        with pytest.raises(ConfigError, match=f"gcs link to UDP 127.0.0.1:{port}"):
            Bridge.create(replace(BridgeConfig(ground_truth=None), links=links))
        # the link bound before the clash was released: its port can be bound again
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as again:
            again.bind(("127.0.0.1", links[0].local_port))


def test_offboard_port_sends_the_stream_where_asked(tmp_path: Path) -> None:
    client = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "hil_bridge", "--config", str(_config(tmp_path, free_port(),
                             free_port())), "--offboard-port", str(client), "--ground-truth", str(tmp_path / "g.csv")],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert proc.stdout is not None
    try:
        for started in proc.stdout:           # pybullet's banner first, then ours once the links are bound
            if started.startswith("hil-bridge: single-static"):
                break
        else:
            raise AssertionError("the bridge never said it had started")
        assert f"->{client}" in started, started
        cl = Client(client)                   # waits for a HEARTBEAT on the port given on the command line
        assert cl.wait("LOCAL_POSITION_NED", 5) is not None
        cl.close()
    finally:
        proc.terminate()
        proc.communicate(timeout=20)
    assert proc.returncode == 0


def _rows(log: GroundTruthLog, n: int, t0: float = 0.0) -> None:
    from hil_bridge.body import RigidState

    for k in range(n):
        t = t0 + k / 240
        st = RigidState(t, (t, 0.0, 1.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                        [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        log.write(st, [0.0] * 4, "OFFBOARD", True, None, "")


def test_ground_truth_rotates_at_its_cap_and_keeps_the_latest_rows(tmp_path: Path) -> None:
    path = tmp_path / "gt.csv"
    log = GroundTruthLog(path, flush_rows=12, max_bytes=20_000)
    _rows(log, 1000)                           # about 190 kB of rows: several rotations
    log.close()
    old, new = read_ground_truth(tmp_path / "gt.csv.1"), read_ground_truth(path)
    assert log.rotations >= 5 and not (tmp_path / "gt.csv.2").exists()
    row = (tmp_path / "gt.csv.1").read_text().splitlines()[1]      # the newest file may hold the header alone
    for f in (path, tmp_path / "gt.csv.1"):
        assert f.stat().st_size <= 20_000 + len(row) + 2
        assert f.read_text().startswith("t_s,x_m,")
    t = np.concatenate([old["t_s"], new["t_s"]])
    assert t[-1] == pytest.approx(999 / 240, abs=1e-6)                  # the newest row is kept
    assert np.allclose(np.diff(t), 1 / 240, atol=1e-6)                   # .1 ends where the file begins


def test_ground_truth_cap_from_the_command_line_and_the_config(tmp_path: Path) -> None:
    gt = tmp_path / "gt.csv"
    cfg = _config(tmp_path, free_port(), free_port())
    r = subprocess.run([sys.executable, "-m", "hil_bridge", "--config", str(cfg),
                        "--ground-truth", str(gt), "--ground-truth-max-mb", "0.02", "--duration", "2",
                        "--realtime-factor", "20"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert gt.stat().st_size < 21_000 and (tmp_path / "gt.csv.1").stat().st_size < 21_000
    assert read_ground_truth(gt)["t_s"][-1] == pytest.approx(2.0 - 1 / 240, abs=1e-3)
    assert BridgeConfig().ground_truth_max_mb == 50.0
    bad = tmp_path / "bad.toml"
    bad.write_text("ground_truth_max_mb = 0\n")
    with pytest.raises(ConfigError, match="ground_truth_max_mb=0"):
        load_config(bad)
