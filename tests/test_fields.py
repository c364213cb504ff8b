"""Declarative config checks (companion.core.fields): one check reads every field's declaration and every rule."""

from __future__ import annotations

import importlib
import math
import re
from dataclasses import MISSING, dataclass, fields, replace
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.core.errors import ConfigError
from companion.core.fields import Bounds, Checked, Rule, also, bounded, check, checked, like, one_of, vector
from companion.planning.cruise import CruiseConfig
from companion.planning.escape import EscapeConfig
from companion.planning.reciprocal import ReciprocalConfig
from companion.vehicle.estimator import EstimatorConfig


@given(st.floats(allow_nan=True, allow_infinity=True), st.booleans(), st.booleans())
def test_bounds_hold_exactly_the_numbers_within(x: float, lo_open: bool, hi_open: bool) -> None:
    b = Bounds(-1.0, 2.0, lo_open, hi_open)
    inside = math.isfinite(x) and (x > -1 if lo_open else x >= -1) and (x < 2 if hi_open else x <= 2)
    assert b.holds(x) is inside


def test_a_bool_a_string_and_a_fraction_for_a_whole_number_are_refused() -> None:
    assert not Bounds(0, 10).holds(True) and not Bounds(0, 10).holds("1")
    assert not Bounds(0, 10, integer=True).holds(1.5) and Bounds(0, 10, integer=True).holds(3)
    assert str(Bounds(0, 10, lo_open=True, unit="m")) == "in (0, 10] m"
    assert str(Bounds(0, math.inf, lo_open=True, unit="m")) == "> 0 m and finite"


@dataclass(frozen=True, slots=True)
class _Cfg:
    speed_mps: float = bounded(1.0, 0, 5, unit="m/s", lo_open=True)
    count: int = bounded(3, 1, 9)
    name: str = "x"


def test_the_error_names_the_field_and_its_bounds() -> None:
    check(_Cfg(), "demo")
    with pytest.raises(ConfigError, match=r"demo\.speed_mps=0\.0 must be in \(0, 5\] m/s"):
        check(_Cfg(speed_mps=0.0), "demo")
    with pytest.raises(ConfigError, match=r"demo\.count=2\.5 must be in \[1, 9\] \(a whole number\)"):
        check(_Cfg(count=2.5), "demo")  # type: ignore[arg-type]


@pytest.mark.parametrize("cls,where", [(CruiseConfig, "cruise"), (EscapeConfig, "escape"),
                                       (ReciprocalConfig, "reciprocal"), (EstimatorConfig, "estimator")])
def test_every_bounded_config_takes_its_defaults_and_refuses_a_nan_by_name(cls: type, where: str) -> None:
    cfg = cls()
    assert cfg.validate() is cfg
    for f in fields(cls):
        if any(isinstance(c, Bounds) for c in f.metadata.get("checks", ())):
            with pytest.raises(ConfigError, match=rf"{where}\.{f.name}=nan"):
                replace(cfg, **{f.name: math.nan}).validate()


def test_generated_toml_is_real_toml_and_round_trips(tmp_path) -> None:
    from companion.core.compat import tomllib
    from companion.core.tomlio import write_toml

    path = write_toml(tmp_path / "g.toml", {"lockstep": True, "seed": None, "goal_m": (0.0, 5.0, 1.0)},
                      {"planner": {"name": "apf-cc", "params": {}, "model": 'a "quoted" path'}},
                      {"link": [{"name": "offboard", "lockstep_client": False}]})
    text = path.read_text()
    assert "True" not in text and "lockstep = true" in text          # TOML booleans, not Python's
    assert tomllib.loads(text) == {"lockstep": True, "goal_m": [0.0, 5.0, 1.0],
                                   "planner": {"name": "apf-cc", "model": 'a "quoted" path'},
                                   "link": [{"name": "offboard", "lockstep_client": False}]}


def test_a_user_facing_name_and_an_optional_field() -> None:
    from dataclasses import dataclass

    from companion.core.fields import bounded, check

    @dataclass(frozen=True)
    class Flags:
        seeds: int = bounded(10, 1, 100, name="--seeds")
        max_time_s: float | None = bounded(None, 0, 1e6, lo_open=True, optional=True)

    class FlagError(ValueError):
        pass

    check(Flags(), "")                                   # None: not set, allowed
    with pytest.raises(FlagError, match=r"--seeds=0 must be in \[1, 100\]"):
        check(Flags(seeds=0), "", FlagError)             # the caller's own error type
    with pytest.raises(ConfigError, match=r"max_time_s=0\.0 must be in \(0, 1e\+06\]"):
        check(Flags(max_time_s=0.0), "")


# ---- every config, one mechanism ---------------------------------------------------------------------------
CONFIG_MODULES = ("companion.config", "companion.eval.compare", "companion.eval.fleet", "companion.eval.harness",
                  "companion.learning.train", "companion.world.shapes", "hil_bridge.config")


def _configs() -> list[type]:
    for m in CONFIG_MODULES:
        importlib.import_module(m)
    out, todo = [], list(Checked.__subclasses__())
    while todo:
        cls = todo.pop()
        out.append(cls)
        todo += cls.__subclasses__()
    return sorted(out, key=lambda c: c.__qualname__)


def test_every_config_is_checked_by_its_declarations_alone_and_takes_its_defaults() -> None:
    configs = _configs()
    assert len(configs) >= 30
    for cls in configs:
        assert "validate" not in vars(cls), f"{cls.__qualname__} writes its own validate()"
        if all(f.default is not MISSING or f.default_factory is not MISSING for f in fields(cls)):
            cfg = cls()
            assert cfg.validate() is cfg, cls.__qualname__


def _bounded_fields(cls: type) -> list[tuple[str, Bounds]]:
    return [(f.metadata.get("name") or f.name, c) for f in fields(cls) for c in f.metadata.get("checks", ())
            if isinstance(c, Bounds)]


def _inside(b: Bounds) -> st.SearchStrategy[Any]:
    hi = min(b.hi, 1e12)
    if b.integer:
        return st.integers(math.floor(b.lo) + 1 if b.lo_open else math.ceil(b.lo),
                           math.ceil(hi) - 1 if b.hi_open and hi == b.hi else math.floor(hi))
    return st.floats(b.lo, hi, exclude_min=b.lo_open, exclude_max=b.hi_open and hi == b.hi)


def _outside(b: Bounds) -> st.SearchStrategy[Any]:
    bad: list[st.SearchStrategy[Any]] = [st.sampled_from([math.nan, math.inf, -math.inf, True, False, "1", None])]
    if b.integer:
        bad += [st.floats(), st.integers(max_value=math.ceil(b.lo) - (0 if b.lo_open else 1))]
        if math.isfinite(b.hi):
            bad.append(st.integers(min_value=math.floor(b.hi) + (0 if b.hi_open else 1)))
    else:
        bad.append(st.floats(max_value=b.lo, exclude_max=not b.lo_open, allow_infinity=False))
        if math.isfinite(b.hi):
            bad.append(st.floats(min_value=b.hi, exclude_min=not b.hi_open, allow_infinity=False))
    return st.one_of(bad)


def _property_configs() -> list[type]:
    """Configs with bounded fields and no rules between them (a rule may refuse a value its field allows)."""
    from companion.config import EngageConfig, FailsafeConfig, LogConfig
    from companion.learning.sim import SimConfig
    from companion.perception.tracker import TrackerConfig
    from companion.planning.params import APFParams
    from hil_bridge.config import AutopilotConfig
    from hil_bridge.zenoh_pub import ZenohConfig

    return [CruiseConfig, EscapeConfig, ReciprocalConfig, EstimatorConfig, SimConfig, TrackerConfig, EngageConfig,
            FailsafeConfig, LogConfig, APFParams, ZenohConfig, AutopilotConfig]


@pytest.mark.parametrize("cls", _property_configs(), ids=lambda c: c.__qualname__)
@given(data=st.data())
def test_any_value_a_field_declares_is_taken_and_any_other_refused_by_name(cls: type, data: st.DataObject) -> None:
    assert not cls.RULES
    name, b = data.draw(st.sampled_from(_bounded_fields(cls)))
    attr = next(f.name for f in fields(cls) if (f.metadata.get("name") or f.name) == name)
    good = data.draw(_inside(b), label="inside")
    assert getattr(replace(cls(), **{attr: good}).validate(), attr) == good
    bad = data.draw(_outside(b), label="outside")
    where = cls.WHERE
    with pytest.raises(cls.ERROR, match=re.escape(f"{where + '.' if where else ''}{name}={bad!r} must be {b}")):
        replace(cls(), **{attr: bad}).validate()


# ---- each kind of declaration -----------------------------------------------------------------------------
def _is_even(n: int) -> bool:
    return n % 2 == 0


@dataclass(frozen=True, slots=True)
class _Part(Checked):
    WHERE = "part"
    name: str = "a"
    size: int = bounded(1, 1, 9)


@dataclass(frozen=True, slots=True)
class _Demo(Checked):
    WHERE = "demo"
    PREFIX = "demo config: "
    RULES = (Rule("lo_m", lambda c: c.lo_m < c.hi_m, "must be below hi_m={hi_m!r}"),
             Rule("part.size", lambda c: c.part.size <= c.count, "must be at most count={count}"),
             Rule("mode", problem=lambda c: None if c.mode != "b" or c.count > 2 else
                  f"needs count > 2, not {c.count}"))

    mode: str = one_of("a", ("a", "b"))
    kind: str = one_of("x", lambda: ["x", "y"], name="--kind")
    xyz: tuple[float, float, float] = vector((0.0, 0.0, 0.0), 3, -1, 1, unit="m")
    lo_m: float = bounded(0.0, 0, 10, unit="m")
    hi_m: float = bounded(1.0, 0, 10, unit="m")
    count: int = also(bounded(4, 0, 100), _is_even, "must be even")
    label: str = checked("ok", lambda v: isinstance(v, str) and "/" not in v, "must be a name without '/'")
    topic: str = checked("t", problem=lambda v: "is empty" if not v else None)
    key: str = checked("", parse=lambda v, name: _refuse(v, name))
    late: float | None = bounded(None, 0, 1, optional=True)
    part: _Part = _Part()
    parts: tuple[_Part, ...] = (_Part("p"), _Part(""))
    copied: float = like(EscapeConfig, "radius_m")


def _refuse(v: str, name: str) -> None:
    if v == "named":
        raise ValueError(f"{name}={v!r}: cannot read it")
    if v == "bare":
        raise ValueError("no such thing")


@pytest.mark.parametrize(("change", "message"), [
    ({"mode": "c"}, "demo config: demo.mode='c' must be one of a, b"),
    ({"mode": 1}, "demo.mode=1 must be one of a, b"),
    ({"kind": "z"}, "demo.--kind='z' must be one of x, y"),
    ({"xyz": (0.0, 0.0)}, "demo.xyz=(0.0, 0.0) must be 3 numbers, each in [-1, 1] m"),
    ({"xyz": (0.0, 0.0, math.nan)}, "demo.xyz=(0.0, 0.0, nan) must be 3 numbers"),
    ({"count": 3}, "demo.count=3 must be even"),
    ({"count": 102}, "demo.count=102 must be in [0, 100] (a whole number)"),
    ({"label": "a/b"}, "demo.label='a/b' must be a name without '/'"),
    ({"topic": ""}, "demo.topic='' is empty"),
    ({"key": "named"}, "demo.key='named': cannot read it"),
    ({"key": "bare"}, "demo.key='bare': no such thing"),
    ({"late": 2.0}, "demo.late=2.0 must be in [0, 1]"),
    ({"part": _Part(size=0)}, "demo.part.size=0 must be in [1, 9]"),
    ({"part": 5}, "demo config: [demo.part] must be a table"),
    ({"parts": (_Part("p"), _Part("q", 10))}, "demo.parts.q.size=10"),
    ({"parts": (_Part(""), _Part("", 10))}, r"demo.parts[1].size=10"),
    ({"copied": 0.0}, "demo.copied=0.0 must be in (0, 10] m"),
    ({"lo_m": 2.0}, "demo.lo_m=2.0 must be below hi_m=1.0"),
    ({"part": _Part(size=6)}, "demo.part.size=6 must be at most count=4"),
    ({"mode": "b", "count": 2}, "demo.mode='b' needs count > 2, not 2"),
])
def test_each_declaration_refuses_by_the_fields_name(change: dict[str, Any], message: str) -> None:
    cfg = _Demo()
    assert cfg.validate() is cfg and replace(cfg, late=0.5, mode="b").validate().mode == "b"
    with pytest.raises(ConfigError, match=re.escape(message)):
        replace(cfg, **change).validate()


def test_rules_are_read_after_the_fields_and_a_section_reports_under_its_parent() -> None:
    with pytest.raises(ConfigError, match=re.escape("demo.hi_m=nan")):      # not the rule, comparing with nan
        _Demo(lo_m=5.0, hi_m=math.nan).validate()
    with pytest.raises(ConfigError, match=r"^part\.size=0 "):               # alone: its own WHERE, no prefix
        _Part(size=0).validate()
    with pytest.raises(ConfigError, match=r"^other\.size=0 "):
        _Part(size=0).validate("other")
    with pytest.raises(ValueError, match=r"^x=.* must be in \[1, 9\]"):
        check(_Part(size=10), "", ValueError, "x=")


def test_one_of_and_a_cross_field_rule_in_the_real_configs(tmp_path: Path) -> None:
    from companion.config import ConfigError as ServiceConfigError
    from companion.config import PlannerConfig, load_service_config
    from companion.eval.fleet import FleetConfig
    from companion.eval.harness import HarnessConfig
    from companion.perception.depth import DepthInputConfig

    with pytest.raises(ConfigError, match=r"harness\.setpoint_mode='attitude' must be one of cruise, position, "):
        HarnessConfig(setpoint_mode="attitude").validate()
    with pytest.raises(ConfigError, match=r"planner\.name='rrt' must be one of auto, apf, .*gnn"):
        PlannerConfig(name="rrt").validate()
    with pytest.raises(ConfigError, match=r"harness\.planner_hz=500\.0 must be at most physics_hz=240"):
        HarnessConfig(planner_hz=500.0).validate()
    assert HarnessConfig(planner_hz=240.0).validate().planner_hz == 240.0
    with pytest.raises(ConfigError, match=r"perception\.depth\.min_range_m=5\.0 must be below max_range_m=4\.0"):
        DepthInputConfig(min_range_m=5.0, max_range_m=4.0).validate()
    with pytest.raises(ConfigError, match=r"fleet\.share_hz=300\.0 must be at most harness\.physics_hz=240"):
        FleetConfig(share_hz=300.0).validate()
    with pytest.raises(ServiceConfigError, match=r"^service config: fleet\.enabled=True needs telemetry\.enabled"):
        load_service_config(None, **{"fleet.enabled": True, "log.path": str(tmp_path / "f.jsonl")})
