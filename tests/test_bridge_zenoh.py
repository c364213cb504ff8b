"""The bridge on Zenoh: ground truth every step and the 3-D scanner's range image; OBSTACLE_DISTANCE_3D."""

from __future__ import annotations

import json
import math
import threading
from dataclasses import replace

import numpy as np
import pytest
import zenoh

from companion.core.wire import RangeImage, ground_truth_key, range_image_key, zenoh_config
from hil_bridge.sensors import SensorConfig
from hil_bridge.zenoh_pub import ZenohConfig
from tests.bridge_helpers import Client, free_port, running_bridge

pytestmark = pytest.mark.slow     # SITL and client tests: `pytest -m "not slow"` is the quick loop


def test_ground_truth_and_range_image_on_zenoh() -> None:
    port = free_port()
    zcfg = ZenohConfig(enabled=True, vehicle="t1", listen=(f"tcp/127.0.0.1:{port}",))
    sensors = SensorConfig(scan3d=True, rate_hz=10.0)
    got_gt: list[dict[str, object]] = []
    got_img: list[RangeImage] = []
    done = threading.Event()

    def on_gt(sample: zenoh.Sample) -> None:
        got_gt.append(json.loads(bytes(sample.payload.to_bytes())))

    def on_img(sample: zenoh.Sample) -> None:
        got_img.append(RangeImage.decode(bytes(sample.payload.to_bytes())))
        if len(got_img) >= 2:
            done.set()

    with running_bridge(scenario="single-static", spawn="start", zenoh=zcfg, sensors=sensors) as (_, cport):
        session = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
        try:
            session.declare_subscriber(ground_truth_key("t1"), on_gt)
            session.declare_subscriber(range_image_key("t1"), on_img)
            assert done.wait(10), "no range image arrived"
        finally:
            session.close()
        cl = Client(cport)
        pts = [cl.wait("OBSTACLE_DISTANCE_3D", 3) for _ in range(3)]
        cl.close()
    assert len(got_gt) > 20
    t = [float(g["t_s"]) for g in got_gt]       # type: ignore[arg-type]
    assert np.allclose(np.diff(t), 1 / 240, atol=1e-6)            # every step, in order
    pos = np.array(got_gt[-1]["pos_m"])
    assert np.allclose(pos, [0, 0, 1], atol=0.05)
    img = got_img[-1]
    assert img.ranges_m.shape == (36, 72)
    # the lowest elevation row (-87.5 deg) sees the ground 1 m below
    assert np.nanmedian(img.ranges_m[0]) == pytest.approx(1.0 / math.sin(math.radians(87.5)), abs=0.03)
    # looking up there is nothing within range
    assert np.isnan(img.ranges_m[-1]).all()
    assert all(p is not None for p in pts)
    down = [p for p in pts if p.z > 0.5]        # FRD: +z is down
    assert down and all(0.9 < p.z < 1.1 for p in down)


def test_zenoh_config_never_scouts_and_rejects_bad_endpoints() -> None:
    conf = zenoh_config(listen=["tcp/127.0.0.1:1"])
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("scouting/gossip/enabled")) is False
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:1"]
    assert json.loads(conf.get_json("connect/endpoints")) == []
    with pytest.raises(ValueError, match="endpoint"):
        zenoh_config(listen=["127.0.0.1:7447"])
    with pytest.raises(ValueError, match="vehicle"):
        replace(ZenohConfig(), vehicle="a/b").validate()


def test_lockstep_goes_past_the_clients_first_message_once_its_images_have_a_subscriber() -> None:
    """Zenoh drops a put no subscriber matches, and a subscription reaches the bridge on Zenoh's own time. The
    bridge holds the run at its lockstep client's first message until the range images have a subscriber, so
    the first scan after that message (50 ms) reaches the client however late it subscribes (here 0.1 s after
    it started speaking, its heartbeats meanwhile granting a lead each)."""
    from pymavlink.dialects.v20 import ardupilotmega as M

    port = free_port()
    zcfg = ZenohConfig(enabled=True, vehicle="t2", listen=(f"tcp/127.0.0.1:{port}",))
    stamps: list[float] = []
    got = threading.Event()

    def on_img(sample: zenoh.Sample) -> None:
        stamps.append(RangeImage.decode(bytes(sample.payload.to_bytes())).t_s)
        got.set()

    with running_bridge(lockstep=True, scenario="single-static", spawn="start", zenoh=zcfg,
                        sensors=SensorConfig(scan3d=True)) as (bridge, cport):
        cl = Client(cport)
        talking = threading.Event()
        stop = threading.Event()

        def talk() -> None:
            while not stop.is_set():
                cl.mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                talking.set()
                stop.wait(0.002)

        talker = threading.Thread(target=talk, daemon=True)
        talker.start()
        assert talking.wait(5)
        assert not got.wait(0.1)                   # nobody subscribed yet: the run holds at the first message
        session = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
        try:
            session.declare_subscriber(range_image_key("t2"), on_img)
            assert got.wait(10), "no range image arrived"
            assert bridge.face.heard_client
        finally:
            stop.set()
            talker.join(5)
            session.close()
            cl.close()
    assert stamps[0] == pytest.approx(0.05, abs=1e-6)
