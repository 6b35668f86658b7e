"""The ranges numeric settings must lie in, checked by one mechanism wherever a number comes in: the
`aod` flags (an argparse `type`), the draccus configs of `aod train`, `lerobot-eval`'s env config and the
policy configs (dataclass field metadata, walked by `check_ranges`), and the reproduction profiles.

A number outside its range is refused before any work starts, with one line naming the flag or field:
an IoU threshold of 2 would silently switch the memory's reuse branch off, zero homes would write an
empty split and exit 0.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import Field, dataclass, field, fields, is_dataclass, replace
from typing import Any

from aod_lerobot.errors import AODInputError, ConfigFieldError


@dataclass(frozen=True)
class Range:
    """lo <= value <= hi (either bound open with `lo_open` / `hi_open`, absent when None); `integer`
    also refuses a fractional number; `optional` lets None through (a setting left to its default);
    NaN never passes, infinity only with `infinite`."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False
    optional: bool = False
    infinite: bool = False  # math.inf is a meaning of its own (no decay), not an overflow

    def describe(self) -> str:
        kind = "an integer" if self.integer else "a number"
        if self.lo is not None and self.hi is not None:
            text = f"{kind} in {'(' if self.lo_open else '['}{_num(self.lo)}, {_num(self.hi)}{')' if self.hi_open else ']'}"
        elif self.lo is not None:
            text = f"{kind} {'>' if self.lo_open else '>='} {_num(self.lo)}"
        elif self.hi is not None:
            text = f"{kind} {'<' if self.hi_open else '<='} {_num(self.hi)}"
        else:
            text = kind
        return text + (" or null" if self.optional else "")

    def contains(self, value: object) -> bool:
        if value is None:
            return self.optional
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return False
        if math.isnan(value) or (math.isinf(value) and not self.infinite) or (self.integer and value != int(value)):
            return False
        if self.lo is not None and (value <= self.lo if self.lo_open else value < self.lo):
            return False
        return not (self.hi is not None and (value >= self.hi if self.hi_open else value > self.hi))

    def check(self, name: str, value: Any, where: str = "") -> Any:
        """`value` itself, or an AODInputError naming `name` (and `where`, e.g. the file) and the range."""
        if not self.contains(value):
            raise AODInputError(f"{where}{name} must be {self.describe()}, got {value!r}")
        return value

    def arg(self) -> Callable[[str], int | float]:
        """An argparse `type`: parses the text as this range's kind and refuses what lies outside it,
        so that argparse names the flag."""

        def parse(text: str) -> int | float:
            try:
                value: int | float = int(text) if self.integer else float(text)
            except ValueError:
                raise argparse.ArgumentTypeError(f"must be {self.describe()}, got {text!r}") from None
            if not self.contains(value):
                raise argparse.ArgumentTypeError(f"must be {self.describe()}, got {text}")
            return value

        parse.__name__ = "integer" if self.integer else "number"  # argparse names the type in its messages
        return parse


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else str(x)


# The ranges most settings share.
COUNT = Range(1, integer=True)  # how many of something: at least one
NON_NEGATIVE_INT = Range(0, integer=True)  # steps or updates that may be skipped, a radius, an index
SEED = Range(0, 2**32 - 1, integer=True)  # numpy's and torch's seeds
POSITIVE = Range(0, lo_open=True)  # a learning rate, a distance, a time constant, a gradient norm
NON_NEGATIVE = Range(0)  # a weight, a coefficient, a noise level, a tolerance
UNIT = Range(0, 1)  # a probability, a discount, an IoU threshold
DECAY = Range(0, lo_open=True, infinite=True)  # a time constant; infinity: no decay


def optional(rng: Range) -> Range:
    return replace(rng, optional=True)


RANGE_KEY = "aod_range"
EACH_KEY = "aod_range_each"


def ranged(default: Any = None, rng: Range = COUNT, *, each: bool = False, **kwargs: Any) -> Any:
    """A dataclass field whose value (each element of it, with `each`) `check_ranges` checks."""
    metadata = {RANGE_KEY: rng, EACH_KEY: each}
    if "default_factory" in kwargs:
        return field(metadata=metadata, **kwargs)
    return field(default=default, metadata=metadata, **kwargs)


def required(rng: Range, *, each: bool = False) -> Any:
    """A field with no default whose value `check_ranges` checks."""
    return field(metadata={RANGE_KEY: rng, EACH_KEY: each})


def check_ranges(obj: object, prefix: str = "--", where: str = "") -> None:
    """Check every `ranged` field of a dataclass and of the dataclasses it holds, naming the first one
    outside its range as `prefix` + its dotted path (`--a2c.gamma`)."""
    _walk(obj, prefix, where, set())


# False while `aod train` parses its flags: its validate() checks the whole config, so that a range error
# is one line from the CLI rather than lerobot's parser's message and exit 1.
_CHECK_ON_BUILD: ContextVar[bool] = ContextVar("aod_check_ranges_on_build", default=True)


@contextmanager
def checked_by_validate() -> Iterator[None]:
    """Configs built inside skip their own range check (`check_config`); the caller's `validate()` runs
    `check_ranges` on the whole config instead."""
    token = _CHECK_ON_BUILD.set(False)
    try:
        yield
    finally:
        _CHECK_ON_BUILD.reset(token)


def check_config(obj: object, prefix: str) -> None:
    """A config's own range check as it is built (`__post_init__`: lerobot-train, lerobot-eval, Python),
    raised as ConfigFieldError so that draccus passes the message on."""
    if not _CHECK_ON_BUILD.get():
        return
    try:
        check_ranges(obj, prefix)
    except AODInputError as exc:
        raise ConfigFieldError(str(exc)) from None


def check_values(cls: type, values: Mapping[str, Any], name: Callable[[str], str], where: str = "") -> None:
    """Check the raw values of a dataclass's `ranged` fields before it is built (a JSON file's), naming
    a field by `name(field_name)`."""
    for f in fields(cls):
        if f.name in values:
            _check_field(f, values[f.name], name(f.name), where)


def _check_field(f: Field, value: Any, name: str, where: str) -> bool:
    rng = f.metadata.get(RANGE_KEY)
    if rng is None:
        return False
    if f.metadata.get(EACH_KEY):
        if not isinstance(value, (list, tuple)):
            raise AODInputError(f"{where}{name} must be a list, each {rng.describe()}, got {value!r}")
        for i, v in enumerate(value):
            rng.check(f"{name}[{i}]", v, where)
    else:
        rng.check(name, value, where)
    return True


def _walk(obj: object, path: str, where: str, seen: set[int]) -> None:
    if id(obj) in seen:
        return
    seen.add(id(obj))
    for f in fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name, None)
        if not _check_field(f, value, f"{path}{f.name}", where) and is_dataclass(value) and not isinstance(value, type):
            _walk(value, f"{path}{f.name}.", where, seen)
