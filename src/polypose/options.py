"""One check for the options dataclasses: a typo or an impossible value is an error where the options are made.

Each options class calls :func:`check_options` from its ``__post_init__`` with the rules of its fields; the error
names the class, the field, the value and what is allowed, e.g. ``BundleAdjustOptions.loss must be one of
'linear', 'huber', 'soft_l1', 'cauchy', got 'hubr'``.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any


def check_options(opts: Any, *, choices: dict[str, Iterable[object]] | None = None, positive: Iterable[str] = (),
                  non_negative: Iterable[str] = (), fractions: Iterable[str] = (),
                  at_least: dict[str, float] | None = None) -> None:
    """Raise ``ValueError`` for the first field of ``opts`` outside its rule; ``None`` passes every numeric rule.

    Parameters
    ----------
    choices : field → allowed values
    positive, non_negative : fields that must be > 0, ≥ 0
    fractions : fields in [0, 1]
    at_least : field → smallest allowed value (counts, e.g. ``{"iterations": 1}``)
    """
    name = type(opts).__name__

    def value(field: str) -> Any:
        return getattr(opts, field)

    for field, allowed in (choices or {}).items():
        allowed = tuple(allowed)
        if value(field) not in allowed:
            raise ValueError(f"{name}.{field} must be one of {', '.join(map(repr, allowed))}, got {value(field)!r}")
    rules: list[tuple[str, str, float, float, bool]] = []  # field, rule, low, high, low excluded
    rules += [(f, "> 0", 0.0, float("inf"), True) for f in positive]
    rules += [(f, "≥ 0", 0.0, float("inf"), False) for f in non_negative]
    rules += [(f, "in [0, 1]", 0.0, 1.0, False) for f in fractions]
    rules += [(f, f"≥ {lo:g}", lo, float("inf"), False) for f, lo in (at_least or {}).items()]
    for field, rule, lo, hi, open_low in rules:
        v = value(field)
        if v is None:
            continue
        number = isinstance(v, (int, float)) and not isinstance(v, bool)
        if not number or not (lo < v <= hi if open_low else lo <= v <= hi):
            raise ValueError(f"{name}.{field} must be {rule}, got {v!r}")
