"""A CAN bus named by a URL: ``canopen://INTERFACE/CHANNEL?node=N&...`` and
``mit://INTERFACE/CHANNEL?node=N&...`` parsed and checked (``parse_bus_url``: the keys are
described in ``jointlab.hw.canopen_driver`` and ``jointlab.hw.mit_can``), the one-line error
without the CAN libraries (``need_can_libraries``) and a ``canopen.Network`` on the bus
(``open_network``).
"""

from __future__ import annotations

import urllib.parse
from dataclasses import dataclass
from pathlib import Path

from jointlab.errors import JointlabError

INTERFACES = ("virtual", "socketcan", "udp_multicast", "pcan", "kvaser", "slcan", "ixxat",
              "vector", "gs_usb", "seeedstudio", "serial")


@dataclass(frozen=True)
class BusUrl:
    """A parsed ``canopen://`` or ``mit://`` URL (see the module docstring)."""

    scheme: str
    interface: str
    channel: str
    node: int
    eds: str | None = None
    bitrate: int | None = None
    joint: str | None = None
    fault_reset: bool = False
    sim: bool = False
    query: tuple[tuple[str, str], ...] = ()

    def get(self, key: str, default: str | None = None) -> str | None:
        return dict(self.query).get(key, default)

    def bus_kwargs(self) -> dict:
        kw: dict = {"interface": self.interface, "channel": self.channel}
        if self.bitrate is not None:
            kw["bitrate"] = self.bitrate
        if self.interface == "virtual":
            kw["receive_own_messages"] = False
        return kw


def parse_bus_url(url: str, scheme: str = "canopen", extra: tuple[str, ...] = (),
                  flag: str = "--robot") -> BusUrl:
    """``SCHEME://INTERFACE/CHANNEL?node=N&...``; a bad part is a JointlabError naming it
    (and the option ``flag`` it came with)."""
    u = urllib.parse.urlsplit(url)
    if u.scheme != scheme:
        raise JointlabError(f"{flag} {url!r}: expected {scheme}://INTERFACE/CHANNEL?node=N")
    iface, chan = u.netloc, u.path.lstrip("/")
    if iface not in INTERFACES:
        raise JointlabError(f"{flag} {url!r}: interface {iface!r} unknown; one of "
                            f"{', '.join(INTERFACES)}")
    if not chan:
        raise JointlabError(f"{flag} {url!r}: no channel (e.g. {scheme}://socketcan/can0)")
    try:
        q = urllib.parse.parse_qsl(u.query, strict_parsing=bool(u.query))
    except ValueError:
        raise JointlabError(f"{flag} {url!r}: bad query {u.query!r}") from None
    known = {"node", "eds", "bitrate", "joint", "fault_reset", "sim", *extra}
    bad = sorted({k for k, _ in q} - known)
    if bad:
        raise JointlabError(f"{flag} {url!r}: unknown parameter {bad[0]!r}; allowed: "
                            f"{', '.join(sorted(known))}")
    d = dict(q)
    node = _int_in(url, "node", d.get("node"), 1, 127, flag)
    bitrate = _int_in(url, "bitrate", d["bitrate"], 10_000, 1_000_000, flag) \
        if "bitrate" in d else None
    for key in ("eds", "joint"):
        if key in d and not Path(d[key]).is_file():
            raise JointlabError(f"{flag} {url!r}: {key} file {d[key]!r} not found")
    flags = {}
    for key in ("fault_reset", "sim"):
        v = d.get(key, "0").lower()
        if v not in ("0", "1", "true", "false"):
            raise JointlabError(f"{flag} {url!r}: {key}={v!r}; allowed 0, 1, true, false")
        flags[key] = v in ("1", "true")
    if flags["sim"] and iface != "virtual":
        raise JointlabError(f"{flag} {url!r}: sim=1 runs a simulated device in this process, "
                            f"on the in-process bus only (virtual); for another bus start "
                            f"jointlab serve-sim --bus ...")
    return BusUrl(scheme, iface, chan, node, d.get("eds"), bitrate, d.get("joint"),
                  flags["fault_reset"], flags["sim"], tuple(q))


def _int_in(url: str, key: str, value: str | None, lo: int, hi: int,
            flag: str = "--robot") -> int:
    if value is None:
        raise JointlabError(f"{flag} {url!r}: needs {key}=N (allowed [{lo}, {hi}])")
    try:
        n = int(value, 0)
    except ValueError:
        n = lo - 1
    if not lo <= n <= hi:
        raise JointlabError(f"{flag} {url!r}: {key}={value!r} outside [{lo}, {hi}]")
    return n


def need_can_libraries() -> None:
    """A one-line error if ``canopen`` / ``python-can`` are not installed."""
    try:
        import can  # noqa: F401
        import canopen  # noqa: F401
    except ImportError as e:
        raise JointlabError(f"--robot canopen:// and mit:// need canopen and python-can "
                            f"(pip install 'jointlab[can]'): {e}") from None


def open_network(url: BusUrl):
    """A connected ``canopen.Network`` on the URL's bus (a one-line error if it fails)."""
    import can
    import canopen

    net = canopen.Network()
    try:
        net.connect(**url.bus_kwargs())
    except (can.CanError, OSError, ValueError, ImportError) as e:
        raise JointlabError(f"cannot open CAN bus {url.interface}/{url.channel}: {e}") from None
    return net
