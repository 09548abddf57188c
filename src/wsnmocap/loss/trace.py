"""Replaying recorded packet-loss traces.

Two file kinds, both plain text; ``#`` starts a comment that runs to the end
of the line.

``flags``
    One received flag per packet, ``1`` = received, ``0`` = lost, in packet
    order. Flags may stand one per line or run together as characters
    (``111011...``); blanks, ``,`` and ``;`` between them are ignored.
``seq``
    The sequence numbers of the packets that arrived (non-negative integers
    separated by blanks, ``,`` or ``;``). Packet ``k`` of the trace is received
    iff ``k`` is listed. Numbers must increase strictly, unless ``modulus`` is
    given for a wrapping counter (e.g. 256 for 8-bit sequence numbers): then a
    number not larger than its predecessor starts the next lap (gaps of a whole
    lap or more cannot be seen and are not reconstructed). The trace length is,
    in order of precedence, ``length``, a ``# packets: N`` comment line (written
    by :func:`write_trace`), or the largest sequence number + 1 — a list of
    numbers alone cannot show losses at its end.

``kind="auto"`` decides: ``flags`` if every token is ``0`` or ``1``, or if every
token is made of the characters 0/1 and the tokens are not a strictly
increasing list of at least two integers; ``seq`` otherwise. A sequence-number
file listing only packets 0 and/or 1 therefore reads as flags: pass the kind
explicitly when in doubt.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np

from ._parse import parse_bool, parse_int, split_params
from ._validate import as_mask, check_int
from .models import LossModel

__all__ = ["TRACE_KINDS", "TraceLoss", "read_trace", "write_trace"]

#: Accepted values of ``kind``.
TRACE_KINDS = ("auto", "flags", "seq")

_SEPARATORS = re.compile(r"[\s,;]+")
_PACKETS_HEADER = re.compile(r"^\s*#\s*packets\s*[:=]\s*(\d+)\s*$", re.IGNORECASE)


def _check_kind(kind) -> str:
    k = str(kind).strip().lower()
    if k not in TRACE_KINDS:
        raise ValueError(f"kind must be one of {', '.join(TRACE_KINDS)}, got {kind!r}")
    return k


def _tokens(text: str) -> list[tuple[int, str]]:
    """``(line number, token)`` for every token outside comments."""
    out = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        body = line.split("#", 1)[0]
        out.extend((lineno, t) for t in _SEPARATORS.split(body) if t)
    return out


def _detect_kind(tokens: list[tuple[int, str]]) -> str:
    words = [t for _, t in tokens]
    if all(w in ("0", "1") for w in words):
        return "flags"
    if all(set(w) <= {"0", "1"} for w in words):
        values = [int(w) for w in words]
        increasing = len(values) >= 2 and all(a < b for a, b in zip(values, values[1:]))
        if not increasing:
            return "flags"
    return "seq"


def read_trace(
    path,
    kind: str = "auto",
    *,
    length: int | None = None,
    modulus: int | None = None,
) -> np.ndarray:
    """Per-packet received flags ``(n,)`` bool from a trace file (formats: module docstring).

    ``length`` and ``modulus`` apply to ``seq`` traces only.
    """
    kind = _check_kind(kind)
    if length is not None:
        length = check_int(length, "length", 1)
    if modulus is not None:
        modulus = check_int(modulus, "modulus", 2)
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ValueError(f"path: cannot read trace file {str(p)!r}: {exc.strerror or exc}") from None
    tokens = _tokens(text)
    if not tokens:
        raise ValueError(f"trace {str(p)!r} holds no packets")
    if kind == "auto":
        kind = _detect_kind(tokens)
    if kind == "flags":
        return _read_flags(tokens, p)
    header = None
    for line in text.splitlines():
        m = _PACKETS_HEADER.match(line)
        if m:
            header = int(m.group(1))
    return _read_seq(tokens, p, length if length is not None else header, modulus)


def _read_flags(tokens, path: Path) -> np.ndarray:
    flags = []
    for lineno, tok in tokens:
        for ch in tok:
            if ch not in "01":
                raise ValueError(
                    f"trace {str(path)!r} line {lineno}: flags must be 0 or 1, got {ch!r}"
                )
            flags.append(ch == "1")
    return np.array(flags, dtype=bool)


def _read_seq(tokens, path: Path, length: int | None, modulus: int | None) -> np.ndarray:
    seq = np.empty(len(tokens), dtype=np.int64)
    lap = 0
    previous = -1
    for i, (lineno, tok) in enumerate(tokens):
        if not tok.isdigit():
            raise ValueError(
                f"trace {str(path)!r} line {lineno}: sequence numbers must be "
                f"non-negative integers, got {tok!r}"
            )
        v = int(tok)
        if modulus is not None:
            if v >= modulus:
                raise ValueError(
                    f"trace {str(path)!r} line {lineno}: sequence number {v} >= modulus={modulus}"
                )
            if i and v <= previous % modulus:
                lap += modulus
            v += lap
        elif v <= previous:
            raise ValueError(
                f"trace {str(path)!r} line {lineno}: sequence numbers must increase, "
                f"{v} follows {previous} (give modulus for a wrapping counter)"
            )
        seq[i] = v
        previous = v
    needed = int(seq[-1]) + 1
    n = needed if length is None else length
    if n < needed:
        raise ValueError(
            f"length={n} is shorter than trace {str(path)!r}, whose last sequence number is {needed - 1}"
        )
    flags = np.zeros(n, dtype=bool)
    flags[seq] = True
    return flags


def write_trace(path, received, kind: str = "flags") -> None:
    """Write per-packet received flags as a ``flags`` or ``seq`` trace file.

    ``seq`` files get a ``# packets: N`` line so losses at the end survive a
    round trip through :func:`read_trace`.
    """
    flags = as_mask(received, "received")
    kind = _check_kind(kind)
    if kind == "auto":
        raise ValueError("kind must be 'flags' or 'seq' when writing, got 'auto'")
    if kind == "flags":
        text = "".join("1\n" if f else "0\n" for f in flags)
    else:
        lines = [f"# packets: {flags.size}"] + [str(k) for k in np.flatnonzero(flags)]
        text = "\n".join(lines) + "\n"
    Path(path).write_text(text)


@dataclass(frozen=True)
class TraceLoss(LossModel):
    """Exact replay of a recorded trace: packet ``k`` is received iff trace packet ``k`` was.

    The file is read (and checked) on construction. When more packets are
    requested than the trace holds, ``sample`` raises ``ValueError`` naming both
    lengths unless ``wrap=True``, which repeats the trace from its start. Extra
    trace packets are left unused. ``seed`` is ignored.

    Profile: ``trace:FILE[,kind=auto|flags|seq][,wrap=true|false][,length=N][,modulus=M]``;
    FILE is everything up to the first comma (so it cannot contain one).
    """

    path: str
    kind: str = "auto"
    wrap: bool = False
    length: int | None = None
    modulus: int | None = None
    flags: np.ndarray = field(init=False, repr=False, compare=False)

    name: ClassVar[str] = "trace"

    def __post_init__(self):
        if not isinstance(self.path, (str, os.PathLike)) or not str(self.path).strip():
            raise ValueError(f"path must name a trace file, got {self.path!r}")
        object.__setattr__(self, "path", str(self.path))
        object.__setattr__(self, "kind", _check_kind(self.kind))
        if not isinstance(self.wrap, (bool, np.bool_)):
            raise ValueError(f"wrap must be True or False, got {self.wrap!r}")
        object.__setattr__(self, "wrap", bool(self.wrap))
        if self.length is not None:
            object.__setattr__(self, "length", check_int(self.length, "length", 1))
        if self.modulus is not None:
            object.__setattr__(self, "modulus", check_int(self.modulus, "modulus", 2))
        if self.kind == "flags" and (self.length is not None or self.modulus is not None):
            raise ValueError("length and modulus apply to kind='seq' traces only")
        flags = read_trace(self.path, self.kind, length=self.length, modulus=self.modulus)
        flags.setflags(write=False)
        object.__setattr__(self, "flags", flags)

    @property
    def n_trace_packets(self) -> int:
        """Packets in the trace."""
        return int(self.flags.size)

    def _sample(self, n, rng, samples_per_packet):
        have = self.flags.size
        if n <= have:
            return self.flags[:n].copy()
        if not self.wrap:
            raise ValueError(
                f"n_packets={n} exceeds the {have} packets of trace {self.path!r}; "
                "use wrap=true to repeat the trace"
            )
        return np.resize(self.flags, n)

    def to_string(self) -> str:
        if "," in self.path:
            raise ValueError(f"path {self.path!r} contains ',' and cannot be written as a profile")
        s = f"trace:{self.path}"
        if self.kind != "auto":
            s += f",kind={self.kind}"
        if self.wrap:
            s += ",wrap=true"
        if self.length is not None:
            s += f",length={self.length}"
        if self.modulus is not None:
            s += f",modulus={self.modulus}"
        return s

    @classmethod
    def from_params(cls, body: str) -> TraceLoss:
        path, _, rest = body.partition(",")
        path = path.strip()
        if not path:
            raise ValueError("trace: missing file name (path)")
        keys = ("kind", "wrap", "length", "modulus")
        kv = split_params(rest, cls.name, keys)
        kwargs: dict = {}
        if "kind" in kv:
            kwargs["kind"] = kv["kind"]
        if "wrap" in kv:
            kwargs["wrap"] = parse_bool(kv["wrap"], "wrap", cls.name)
        for key in ("length", "modulus"):
            if key in kv:
                kwargs[key] = parse_int(kv[key], key, cls.name)
        return cls(path, **kwargs)
