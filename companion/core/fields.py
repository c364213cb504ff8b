"""Declarative config checks: each field says what it may hold where it is declared, each class lists what must
hold between its fields, and one `check` reads them all, so a config's limits are data beside its defaults rather
than code in a validate().

    @dataclass(frozen=True, slots=True)
    class DepthInputConfig(Checked):
        WHERE = "perception.depth"           # what its fields are named under when it is checked alone
        RULES = (Rule("min_range_m", lambda c: c.min_range_m < c.max_range_m,
                      "must be below max_range_m={max_range_m!r}"),)

        stamp_clock: str = one_of("system", STAMP_CLOCKS)
        mount_m: tuple[float, float, float] = vector((0.1, 0.0, 0.0), 3, -360, 360, unit="m")
        image_topic: str = checked("/camera/camera/depth/image_rect_raw", problem=ros2.check_topic)
        min_range_m: float = bounded(0.2, 0, 100, unit="m")
        max_range_m: float = bounded(10.0, 0, 100, unit="m", lo_open=True)

    cfg.validate()         # check(cfg, cfg.WHERE): the config itself, or a ConfigError naming the field

One field, one declaration (each takes `name`, what the user calls the field where that is not its name, e.g. a
CLI flag, and `optional`: None is allowed and means "not set"):
- bounded: a number (not a bool), finite, within lo..hi (either end open), a whole number where the default is one
- one_of: one of a few strings (a tuple, or a function giving them)
- vector: n numbers (any count where n is None), each within lo..hi
- checked: anything else about the one value: a predicate and what it says (`holds`, `why`), a function saying
  why the value is refused (`problem`, None: it is fine), or a parser whose ValueError says why (`parse`)
- also: one more check on a field declared with one of the above
- like: another config's field with its default and checks (a section that repeats another's fields)

Between fields: the class's RULES, each `Rule(field, holds, why)`: `holds(cfg)` must be true, else the error names
`field` (a dotted path into a section, "fleet.enabled", where the rule spans sections) and says `why`, formatted
with the config's fields ("{max_range_m!r}", "{harness.physics_hz:g}"); `Rule(field, problem=...)` where the why
is computed. A rule is a predicate and a sentence: a class's rules read as a list of what must hold, above its
fields, with nothing to override or call, and a lambda over the config covers every rule the configs have (orders,
products, divisibility, "x needs y") without a vocabulary of rule kinds to learn.

check(obj, where) checks each field in declaration order, then the class's rules, so a rule may take each field as
valid on its own. A field holding a Checked config (a section) is checked in turn as `where.field`, and must be of
its declared type; so is each element of a tuple of them, named by its `name` (else its index). The first problem
raises `error` (the class's ERROR, ConfigError unless it says otherwise; a section raises its parent's) as
"PREFIX where.name=value why"; a why beginning with ':' follows the value directly.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import MISSING, Field, dataclass, field, fields
from typing import Any, ClassVar, Protocol, TypeVar

from companion.core.errors import ConfigError

REQUIRED: Any = MISSING        # a declared field with no default: the caller must give it
_REPR_LIMIT = 80               # a value's repr in a message is cut here (a tuple of sections would fill a screen)


class Check(Protocol):
    def problem(self, value: Any, path: str) -> str | None:
        """Why `value` (the field at `path`) is refused, None where it is fine."""


@dataclass(frozen=True, slots=True)
class Bounds:
    """lo..hi, each end closed unless said open; `integer`: whole numbers only."""

    lo: float
    hi: float
    lo_open: bool = False
    hi_open: bool = False
    unit: str = ""
    integer: bool = False

    def holds(self, v: object) -> bool:
        if isinstance(v, bool) or not isinstance(v, int if self.integer else (int, float)):
            return False
        x = float(v)
        return (math.isfinite(x) and (x > self.lo if self.lo_open else x >= self.lo)
                and (x < self.hi if self.hi_open else x <= self.hi))

    def problem(self, value: Any, path: str = "") -> str | None:
        return None if self.holds(value) else f"must be {self}"

    def __str__(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        kind = " (a whole number)" if self.integer else ""
        if math.isinf(self.hi):
            return f"{'>' if self.lo_open else '>='} {self.lo:g}{unit}{kind or ' and finite'}"
        text = f"{'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}{')' if self.hi_open else ']'}"
        return f"in {text}{unit}{kind}"


@dataclass(frozen=True, slots=True)
class Choice:
    """One of `choices`: a tuple, or a function giving them (a list that grows as plugins load)."""

    choices: tuple[str, ...] | Callable[[], Sequence[str]]

    def problem(self, value: Any, path: str = "") -> str | None:
        known = self.choices() if callable(self.choices) else self.choices
        return None if isinstance(value, str) and value in known else f"must be one of {', '.join(known)}"


@dataclass(frozen=True, slots=True)
class Vector:
    """`n` numbers (any count where n is None), a tuple or a list, each within `each`."""

    n: int | None
    each: Bounds

    def problem(self, value: Any, path: str = "") -> str | None:
        ok = (isinstance(value, tuple | list) and (self.n is None or len(value) == self.n)
              and all(self.each.holds(x) for x in value))
        return None if ok else f"must be {'' if self.n is None else f'{self.n} '}numbers, each {self.each}"


@dataclass(frozen=True, slots=True)
class Custom:
    """Any other check of one value: `problem(value)` says why it is refused (None: fine)."""

    explain: Callable[[Any], str | None]

    def problem(self, value: Any, path: str = "") -> str | None:
        return self.explain(value)


@dataclass(frozen=True, slots=True)
class Parsed:
    """A value is fine where `parse(value, path)` raises no ValueError; the error's message is the why (the
    project's parsers name the field themselves, as `path=value: ...`, given its path)."""

    parse: Callable[[Any, str], object]

    def problem(self, value: Any, path: str) -> str | None:
        try:
            self.parse(value, path)
        except ValueError as e:
            text, own = str(e), f"{path}={value!r}"
            if text.startswith(own):
                rest = text[len(own):]
                return rest if rest.startswith(":") else rest.lstrip()
            return f": {text}"
        return None


def _field(default: Any, checks: tuple[Check, ...], name: str, optional: bool) -> Any:
    return field(default=default, metadata={"checks": checks, "name": name, "optional": optional})


def bounded(default: Any, lo: float, hi: float, *, unit: str = "", lo_open: bool = False, hi_open: bool = False,
            name: str = "", optional: bool = False, integer: bool | None = None) -> Any:
    """A number within lo..hi; `integer`: whole numbers only (default: where the default is an int)."""
    if integer is None:
        integer = isinstance(default, int) and not isinstance(default, bool)
    return _field(default, (Bounds(lo, hi, lo_open, hi_open, unit, integer),), name, optional)


def one_of(default: Any, choices: tuple[str, ...] | Callable[[], Sequence[str]], *, name: str = "",
           optional: bool = False) -> Any:
    """One of `choices` (a tuple, or a function giving them)."""
    return _field(default, (Choice(choices),), name, optional)


def vector(default: Any, n: int | None, lo: float, hi: float, *, unit: str = "", lo_open: bool = False,
           hi_open: bool = False, name: str = "", optional: bool = False) -> Any:
    """n numbers (any count where n is None), each within lo..hi."""
    return _field(default, (Vector(n, Bounds(lo, hi, lo_open, hi_open, unit)),), name, optional)


def _custom(holds: Callable[[Any], bool] | None, why: str, problem: Callable[[Any], str | None] | None,
            parse: Callable[[Any, str], object] | None) -> Check:
    if (holds is not None) + (problem is not None) + (parse is not None) != 1:
        raise TypeError("checked: give one of holds (with why), problem or parse")
    if parse is not None:
        return Parsed(parse)
    if problem is not None:
        return Custom(problem)
    assert holds is not None
    test = holds
    return Custom(lambda v: None if test(v) else why)


def checked(default: Any, holds: Callable[[Any], bool] | None = None, why: str = "", *,
            problem: Callable[[Any], str | None] | None = None, parse: Callable[[Any, str], object] | None = None,
            name: str = "", optional: bool = False) -> Any:
    """A value of which `holds(value)` is true (else the error says `why`), or against which `problem(value)`
    says nothing, or which `parse(value, path)` takes without a ValueError."""
    return _field(default, (_custom(holds, why, problem, parse),), name, optional)


def also(declared: Any, holds: Callable[[Any], bool] | None = None, why: str = "", *,
         problem: Callable[[Any], str | None] | None = None,
         parse: Callable[[Any, str], object] | None = None) -> Any:
    """The field `declared` (from bounded, one_of, vector or checked) with one more check, as checked takes it,
    made after its own."""
    f: Field[Any] = declared
    meta = {**f.metadata, "checks": (*f.metadata["checks"], _custom(holds, why, problem, parse))}
    return field(default=f.default, default_factory=f.default_factory, metadata=meta)


def like(cls: type, attr: str, default: Any = MISSING) -> Any:
    """Field `attr` of the config `cls` (its checks, and its default unless one is given)."""
    f = next(f for f in fields(cls) if f.name == attr)
    return field(default=f.default if default is MISSING else default, metadata=f.metadata)


@dataclass(frozen=True, slots=True)
class Rule:
    """What must hold between fields: `holds(cfg)` true, else the error names `field` and says `why` (formatted
    with the config's fields); or `problem(cfg)` saying why not (None: it holds)."""

    field: str
    holds: Callable[[Any], bool] | None = None
    why: str = ""
    problem: Callable[[Any], str | None] | None = None

    def broken(self, cfg: Any) -> str | None:
        if self.problem is not None:
            return self.problem(cfg)
        if self.holds is None or self.holds(cfg):
            return None
        return self.why.format(**_values(cfg))


C = TypeVar("C", bound="Checked")


class Checked:
    """A config checked by its declarations: `validate()` runs check() on it and returns it.

    WHERE: what its fields are named under when it is checked alone (formatted with its fields, "links.{name}");
    PREFIX: said before every message ("service config: "); ERROR: what it raises; RULES: its Rules."""

    __slots__ = ()
    WHERE: ClassVar[str] = ""
    PREFIX: ClassVar[str] = ""
    ERROR: ClassVar[type[ValueError]] = ConfigError
    RULES: ClassVar[tuple[Rule, ...]] = ()

    def validate(self: C, where: str | None = None) -> C:
        """Itself if every declared check and rule holds (named under `where`, default WHERE); else ERROR."""
        check(self, self.WHERE.format(**_values(self)) if where is None else where, self.ERROR, self.PREFIX)
        return self


@dataclass(frozen=True, slots=True)
class _Spec:
    attr: str
    name: str                            # as messages name it
    checks: tuple[Check, ...]
    optional: bool
    section: type | None                 # a Checked config's class, where the field is one


_SPECS: dict[type, tuple[_Spec, ...]] = {}


def _specs(cls: type) -> tuple[_Spec, ...]:
    known = _SPECS.get(cls)
    if known is not None:
        return known
    out = []
    for f in fields(cls):
        factory, default = f.default_factory, f.default
        section = (factory if isinstance(factory, type) and issubclass(factory, Checked)
                   else type(default) if isinstance(default, Checked) else None)
        out.append(_Spec(f.name, f.metadata.get("name") or f.name, f.metadata.get("checks", ()),
                         bool(f.metadata.get("optional")), section))
    _SPECS[cls] = tuple(out)
    return _SPECS[cls]


def _values(cfg: Any) -> dict[str, Any]:
    return {f.name: getattr(cfg, f.name) for f in fields(cfg)}


def _join(where: str, name: str) -> str:
    return f"{where}.{name}" if where else name


def _say(prefix: str, path: str, value: Any, why: str) -> str:
    text = " ".join(repr(value).split())
    if len(text) > _REPR_LIMIT:
        text = text[:_REPR_LIMIT] + "..."
    return f"{prefix}{path}={text}{'' if why.startswith(':') else ' '}{why}"


def check(obj: Any, where: str = "", error: type[ValueError] = ConfigError, prefix: str = "") -> None:
    """Every declared check of the dataclass `obj`'s fields, its sections' and its rules; the first that fails
    raises `error` naming the field as `where.name` (the field's declared name where it has one)."""
    for spec in _specs(type(obj)):
        value = getattr(obj, spec.attr)
        path = _join(where, spec.name)
        if value is None and spec.optional:
            continue
        for c in spec.checks:
            why = c.problem(value, path)
            if why is not None:
                raise error(_say(prefix, path, value, why))
        if spec.section is not None and not isinstance(value, spec.section):
            raise error(f"{prefix}[{path}] must be a table")
        if isinstance(value, Checked):
            check(value, _join(where, spec.attr), error, prefix)
        elif isinstance(value, tuple) and value and all(isinstance(v, Checked) for v in value):
            for i, item in enumerate(value):
                label = getattr(item, "name", None)
                tail = f".{label}" if isinstance(label, str) and label else f"[{i}]"
                check(item, _join(where, spec.attr + tail), error, prefix)
    for rule in getattr(type(obj), "RULES", ()):
        why = rule.broken(obj)
        if why is not None:
            head, _, rest = rule.field.partition(".")
            named = next((s.name for s in _specs(type(obj)) if s.attr == head), head)
            value = functools.reduce(getattr, rule.field.split("."), obj)
            raise error(_say(prefix, _join(where, named + ("." + rest if rest else "")), value, why))
