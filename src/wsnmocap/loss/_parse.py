"""Tokenising the ``key=value`` bodies of loss-profile strings (see :mod:`.profile`)."""

from __future__ import annotations

from collections.abc import Sequence

_TRUE = {"true", "1", "yes", "on"}
_FALSE = {"false", "0", "no", "off"}


def split_params(
    body: str,
    model: str,
    allowed: Sequence[str],
    *,
    required: Sequence[str] = (),
    positional: str | None = None,
) -> dict[str, str]:
    """Split ``"k=v,k=v"`` into ``{k: v}`` (keys lower-cased, blanks stripped).

    ``positional`` names the key a bare first item stands for (``bernoulli:0.1``).
    Errors name the model and the offending key or fragment.
    """
    text = body.strip()
    items = [s.strip() for s in text.split(",")] if text else []
    out: dict[str, str] = {}
    for i, item in enumerate(items):
        if not item:
            raise ValueError(f"{model}: empty parameter in {body!r}")
        if "=" in item:
            key, _, value = item.partition("=")
            key, value = key.strip().lower(), value.strip()
        elif positional is not None and i == 0:
            key, value = positional, item
        else:
            raise ValueError(f"{model}: expected key=value, got {item!r}")
        if key not in allowed:
            raise ValueError(
                f"{model}: unknown parameter {key!r}; expected one of {', '.join(allowed)}"
            )
        if key in out:
            raise ValueError(f"{model}: parameter {key!r} given twice")
        if not value:
            raise ValueError(f"{model}: parameter {key!r} has no value")
        out[key] = value
    for key in required:
        if key not in out:
            raise ValueError(f"{model}: missing parameter {key!r}")
    return out


def parse_float(value: str, key: str, model: str) -> float:
    try:
        return float(value)
    except ValueError:
        raise ValueError(f"{model}: parameter {key}={value!r} is not a number") from None


def parse_int(value: str, key: str, model: str) -> int:
    try:
        return int(value)
    except ValueError:
        raise ValueError(f"{model}: parameter {key}={value!r} is not an integer") from None


def parse_int_list(value: str, key: str, model: str) -> tuple[int, ...]:
    """``"80;400"`` -> ``(80, 400)``."""
    parts = [p.strip() for p in value.split(";")]
    if any(not p for p in parts):
        raise ValueError(f"{model}: parameter {key}={value!r} has an empty list item")
    return tuple(parse_int(p, key, model) for p in parts)


def parse_bool(value: str, key: str, model: str) -> bool:
    v = value.strip().lower()
    if v in _TRUE:
        return True
    if v in _FALSE:
        return False
    raise ValueError(f"{model}: parameter {key}={value!r} is not true/false")


def format_float(x: float) -> str:
    """Shortest text that parses back to exactly ``x`` (Python's float repr)."""
    return repr(float(x))
