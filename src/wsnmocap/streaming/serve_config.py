"""What a serve session is asked to do: :class:`ServeConfig`, and the ``[outputs]`` table of a body file.

Every value is checked for type and range where it enters (a constructor
argument or a body-file key) and an error names the key, e.g.
``body.toml: outputs.record: must be a file name (a non-empty string), got 5``.
Everything a session opens listens on this machine only unless asked:
``host`` 127.0.0.1, LSL discovery on the machine (``lsl_scope``), WebSocket
clients from pages of this machine (``ws_origins``).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ..arrays import check_int, check_real
from .body import BodyConfig, BodyConfigError, arm_body, body_from_dict

__all__ = ["OUTPUT_KEYS", "LSL_SCOPES", "ServeConfig", "load_serve_file", "is_loopback", "parse_host_port"]

#: ``lsl_scope`` values: "machine" (discovery on this machine only) or "network" (liblsl's own configuration).
LSL_SCOPES = ("machine", "network")


def is_loopback(host: str) -> bool:
    """Whether binding ``host`` keeps a server on this machine (127.0.0.0/8, ::1, "localhost")."""
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


#: Keys of the optional ``[outputs]`` table of a serve configuration file (see :func:`load_serve_file`).
OUTPUT_KEYS = ("udp", "host", "serial", "framing", "baudrate", "lsl", "osc", "ws", "record")


def parse_host_port(text: str, what: str) -> tuple[str, int]:
    host, sep, port = str(text).rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{what} must be HOST:PORT with a port in 1..65535, got {text!r}")
    return host.strip("[]"), int(port)


def _port(v, what: str, allow_zero: bool = True) -> int:
    return check_int(v, what, lo=0 if allow_zero else 1, hi=65535)


@dataclass(frozen=True)
class ServeConfig:
    """Everything a serve session needs.

    body
        The body configuration (nodes, joints, estimators, receiver settings).
    udp_ports
        UDP ports to listen on (0: any free port; read :attr:`Session.udp_addresses`).
    host
        Address the UDP and WebSocket servers bind (127.0.0.1 by default: this
        machine only).
    serial, framing, baudrate
        Serial ports or pyserial URLs to read COBS/SLIP-framed packets from.
    lsl
        LSL stream name prefix (``<name>-segments``, ``<name>-joints``), or None.
    lsl_scope
        "machine" (default): liblsl is configured, before its first use in the
        process, to resolve on this machine only (no multicast groups, no
        IPv6; :func:`~wsnmocap.outputs.use_local_only_config`); liblsl has no
        bind address, so its data (TCP) and time (UDP) ports still listen on
        every interface: a firewall keeps them local. "network": liblsl's own
        configuration (``LSLAPICFG``, ``lsl_api.cfg``), discoverable on the LAN.
    osc
        ``(host, port)`` to send OSC bundles to, or None.
    ws
        WebSocket port (0: any free one), or None.
    ws_origins
        ``Origin`` headers WebSocket clients may send besides pages served from
        this machine (http(s)://localhost, 127.0.0.1, [::1], any port) and
        clients that send none.
    ws_max_clients
        WebSocket clients served at once; more are refused (HTTP 503).
    record, overwrite
        Recording file (HDF5) to write, and whether to replace an existing one.
    record_writer
        Where it is written: "process" (default: a child process, so HDF5
        neither stalls the loop nor can crash the session) or "thread".
    record_reserve
        Bytes to keep free on the recording's file system: below that the
        recording stops (disk full) and the session goes on.
    duration
        Seconds after which the session ends by itself (None: until stopped).
    status, status_interval
        Show the live status table; its refresh period (s).
    flush_interval
        The recorder writes at least this often (s).
    poll_interval
        Longest wait of the receive loop between polls (s).
    queue_size
        Datagrams that may wait for the receiver before the oldest are dropped.
    receive_buffer
        Socket receive buffer asked for on each UDP endpoint (bytes; the
        kernel caps it at ``net.core.rmem_max``), so a burst or a short stall
        of the loop does not overflow the default ~200 kB (about 200
        datagrams); None keeps the system default.
    progress
        Print one progress line a second to stderr (for non-interactive runs).
    metadata
        Extra metadata for the recording.
    """

    body: BodyConfig = field(default_factory=arm_body)
    udp_ports: tuple[int, ...] = (5005,)
    host: str = "127.0.0.1"
    serial: tuple[str, ...] = ()
    framing: str = "cobs"
    baudrate: int = 115200
    lsl: str | None = None
    lsl_scope: str = "machine"
    osc: tuple[str, int] | None = None
    ws: int | None = None
    ws_origins: tuple[str, ...] = ()
    ws_max_clients: int = 16
    record: Path | None = None
    overwrite: bool = False
    record_writer: str = "process"
    record_reserve: int = 4 << 20
    duration: float | None = None
    status: bool = True
    status_interval: float = 0.25
    flush_interval: float = 1.0
    poll_interval: float = 0.05
    queue_size: int = 65536
    receive_buffer: int | None = 4 << 20
    progress: bool = False
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.body, BodyConfig):
            raise ValueError(f"body must be a BodyConfig, got {type(self.body).__name__}")
        object.__setattr__(self, "udp_ports", tuple(_port(p, "udp port") for p in self.udp_ports))
        object.__setattr__(self, "serial", tuple(str(s) for s in self.serial))
        if not self.udp_ports and not self.serial:
            raise ValueError("a session needs an input: at least one UDP port or serial port")
        if not isinstance(self.host, str) or not self.host:
            raise ValueError(f"host must be an address to bind, got {self.host!r}")
        if self.lsl is not None and (not isinstance(self.lsl, str) or not self.lsl.strip()):
            raise ValueError(f"lsl must be a stream name, got {self.lsl!r}")
        if self.osc is not None:
            osc = parse_host_port(self.osc, "osc") if isinstance(self.osc, str) else tuple(self.osc)
            if len(osc) != 2 or not isinstance(osc[0], str):
                raise ValueError(f"osc must be (host, port), got {self.osc!r}")
            object.__setattr__(self, "osc", (osc[0], _port(osc[1], "osc port", allow_zero=False)))
        if self.ws is not None:
            object.__setattr__(self, "ws", _port(self.ws, "ws port"))
        if self.record_writer not in ("process", "thread"):
            raise ValueError(f"record_writer must be 'process' or 'thread', got {self.record_writer!r}")
        check_int(self.record_reserve, "record_reserve", lo=0, hi=1 << 50)
        if self.lsl_scope not in LSL_SCOPES:
            raise ValueError(f"lsl_scope must be one of {', '.join(LSL_SCOPES)}, got {self.lsl_scope!r}")
        if isinstance(self.ws_origins, str) or not all(isinstance(o, str) and o for o in self.ws_origins):
            raise ValueError(f"ws_origins must be a list of origins such as 'http://host:8000', got {self.ws_origins!r}")
        object.__setattr__(self, "ws_origins", tuple(self.ws_origins))
        check_int(self.ws_max_clients, "ws_max_clients", lo=1, hi=10_000)
        if self.record is not None:
            if not isinstance(self.record, (str, Path)) or not str(self.record).strip():
                raise ValueError(f"record must be a file name, got {self.record!r}")
            object.__setattr__(self, "record", Path(self.record))
        for name in ("status_interval", "flush_interval", "poll_interval"):
            check_real(getattr(self, name), name, lo=0, lo_open=True)
        if self.duration is not None:
            check_real(self.duration, "duration", lo=0, lo_open=True, finite=False)
        check_int(self.queue_size, "queue_size", lo=1)
        if self.receive_buffer is not None:
            check_int(self.receive_buffer, "receive_buffer", lo=1)


def load_serve_file(path) -> tuple[BodyConfig, dict]:
    """Read a body configuration TOML file that may carry an ``[outputs]`` table.

    ``[outputs]`` keys (all optional): ``udp`` (port or list of ports),
    ``host``, ``serial`` (URL or list), ``framing``, ``baudrate``, ``lsl``
    (stream name, or true for "wsnmocap"), ``osc`` ("HOST:PORT"), ``ws``
    (port), ``record`` (file). Returns the body and the outputs as
    :class:`ServeConfig` keyword arguments (command-line flags override them).
    Raises :class:`~.body.BodyConfigError` naming the file and key.
    """
    p = Path(path)
    try:
        d = tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise BodyConfigError(f"{p}: cannot read body configuration: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise BodyConfigError(f"{p}: invalid TOML: {exc}") from None
    out = d.pop("outputs", {})
    if not isinstance(out, dict):
        raise BodyConfigError(f"{p}: outputs: must be a table")
    for k in out:
        if k not in OUTPUT_KEYS:
            raise BodyConfigError(f"{p}: outputs.{k}: unknown key; expected one of {', '.join(OUTPUT_KEYS)}")
    body = body_from_dict(d, str(p))
    kw: dict = {}
    for key, value in out.items():
        try:
            kw.update(_OUTPUT_PARSERS[key](value))
        except (TypeError, ValueError) as exc:
            raise BodyConfigError(f"{p}: outputs.{key}: {exc}") from None
    return body, kw


def _text(v, what: str) -> str:
    if not isinstance(v, str) or not v.strip():
        raise ValueError(f"must be {what} (a non-empty string), got {v!r}")
    return v


def _texts(v, what: str) -> tuple[str, ...]:
    return tuple(_text(x, what) for x in (v if isinstance(v, list) else [v]))


def _lsl_name(v) -> str | None:
    if isinstance(v, bool):
        return "wsnmocap" if v else None
    return _text(v, "a stream name or true/false")


def _baudrate(v) -> int:
    return check_int(v, "baudrate", lo=1, hi=10_000_000)


def _framing(v) -> str:
    if v not in ("cobs", "slip"):
        raise ValueError(f"must be 'cobs' or 'slip', got {v!r}")
    return v


def _ports(v) -> tuple[int, ...]:
    return tuple(_port(x, "port") for x in (v if isinstance(v, list) else [v]))


# [outputs] key -> ServeConfig keyword arguments from its value (type and range checked; errors name the key).
_OUTPUT_PARSERS = {
    "udp": lambda v: {"udp_ports": _ports(v)},
    "host": lambda v: {"host": _text(v, "an address to bind")},
    "serial": lambda v: {"serial": _texts(v, "a serial port or pyserial URL")},
    "framing": lambda v: {"framing": _framing(v)},
    "baudrate": lambda v: {"baudrate": _baudrate(v)},
    "lsl": lambda v: {"lsl": _lsl_name(v)},
    "osc": lambda v: {"osc": parse_host_port(_text(v, "HOST:PORT"), "osc")},
    "ws": lambda v: {"ws": _port(v, "ws")},
    "record": lambda v: {"record": Path(_text(v, "a file name"))},
}
assert set(_OUTPUT_PARSERS) == set(OUTPUT_KEYS)
