"""One validation mechanism for every config dataclass (controller, environment, training,
oracle): a config lists its fields' rules, and `validate` checks them all and raises one
ValueError naming the class, the field and the bad value:

    ValueError: ControllerConfig.horizon = 0: must be an int >= 1

A rule is a function value -> None (fine) or the reason it is not (a str). The rules below
are the ones the configs share; cross-field checks (lo <= hi, names that exist elsewhere)
stay in the config's own __post_init__, through `fail`. Importable without jax.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

Rule = Callable[[object], "str | None"]


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def boolean(v):
    return None if isinstance(v, bool) else "must be True or False"


def int_at_least(lo: int) -> Rule:
    def rule(v):
        ok = isinstance(v, int) and not isinstance(v, bool) and v >= lo
        return None if ok else f"must be an int >= {lo}"
    return rule


def positive(v):
    return None if _number(v) and math.isfinite(v) and v > 0 else "must be a finite number > 0"


def non_negative(v):
    return None if _number(v) and math.isfinite(v) and v >= 0 else "must be a finite number >= 0"


def unit_interval(v):
    return None if _number(v) and 0.0 <= v <= 1.0 else "must be in [0, 1]"


def half_open_unit(v):
    return None if _number(v) and 0.0 < v <= 1.0 else "must be in (0, 1]"


def open_interval(lo: float, hi: float) -> Rule:
    def rule(v):
        return None if _number(v) and lo < v < hi else f"must be in ({lo:g}, {hi:g})"
    return rule


def one_of(choices) -> Rule:
    choices = tuple(choices)

    def rule(v):
        return None if v in choices else f"choose one of {sorted(choices)}"
    return rule


def optional(inner: Rule, none_means: str) -> Rule:
    """None is allowed (and means `none_means`), otherwise `inner` applies."""
    def rule(v):
        if v is None:
            return None
        why = inner(v)
        return None if why is None else f"must be None ({none_means}) or {why.removeprefix('must be ')}"
    return rule


def bool_rules(cls) -> dict[str, Rule]:
    """`boolean` for every bool-annotated field of a config dataclass."""
    return {f.name: boolean for f in dataclasses.fields(cls) if f.type in ("bool", bool)}


def fail(obj, name: str, why: str):
    """Raises the ValueError of a failed check on obj.<name>."""
    raise ValueError(f"{type(obj).__name__}.{name} = {getattr(obj, name)!r}: {why}")


def validate(obj, rules: dict[str, Rule]) -> None:
    """Checks every (field, rule) of `rules` on obj; the first failure raises."""
    for name, rule in rules.items():
        why = rule(getattr(obj, name))
        if why is not None:
            fail(obj, name, why)


__all__ = ["Rule", "boolean", "bool_rules", "int_at_least", "positive", "non_negative", "unit_interval",
           "half_open_unit", "open_interval", "one_of", "optional", "fail", "validate"]
