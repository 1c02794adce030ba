"""The log layer: ``Log`` (columns over time plus metadata), CSV in and out (round-trip exact),
and ``read_any`` (a CSV or an MCAP file by its suffix). Submodules: ``ros2`` (the ROS 2
row layout of a control cycle), ``mcap`` (the crash-safe MCAP writer and its reader).
Everything that reads or writes a log (``ident``, ``hw``, ``live``) imports it from here;
it imports no layer above ``errors`` and ``files``.

CSV layout (v2): a plain header row (``t,theta,theta_dot,tau,tau_des,u,...``) then rows
written with 17 significant digits, which parse back to the same doubles; an infinity is
written ``1e999`` / ``-1e999`` (pandas, polars and DuckDB all read it as a float; DuckDB's
sniffer types a column of ``inf`` as a date). So ``pandas.read_csv(path)`` and
``polars.read_csv(path)`` read it with no options. The metadata and each column's unit go
to a sidecar JSON next to it (``run.csv`` -> ``run.meta.json``, see ``meta_path``).
v1 files (``# jointlab-log v1`` and ``# meta: {json}`` lines before the header) still load,
and so do other CSVs with a header row (and optional ``#`` comment lines).
"""

from __future__ import annotations

import io
import json
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import numpy as np

from jointlab.errors import JointlabError
from jointlab.files import atomic_write, check_input, read_error, read_json

#: units of the standard columns
UNITS = {
    "t": "s", "theta": "rad", "theta_dot": "rad/s", "tau": "N m", "tau_des": "N m",
    "u": "command units", "tau_ext": "N m", "theta_ref": "rad", "theta_dot_ref": "rad/s",
    "tau_ff": "N m", "tau_stop": "N m",
}
#: units a column name's suffix names (longest first), for plant signals and metrics
SUFFIX_UNITS = (("_nm_s_per_rad", "N m s/rad"), ("_nms_per_rad", "N m s/rad"),
                ("_nm_per_rad", "N m/rad"), ("_m3_per_s", "m^3/s"), ("_rad_s", "rad/s"),
                ("_db", "dB"), ("_deg", "deg"), ("_hz", "Hz"), ("_pct", "%"),
                ("_percent", "%"), ("_rad", "rad"), ("_nm", "N m"),
                ("_frac", "-"), ("_pa", "Pa"), ("_a", "A"), ("_n", "N"), ("_m", "m"),
                ("_s", "s"))
MAGIC = "# jointlab-log v1"
#: the sidecar's "format" and "version"
FORMAT, VERSION = "jointlab-log", 2
#: how an infinity is written in CSV (logs and tables): a float to pandas, polars and DuckDB
INF_TEXT = "1e999"
#: rows formatted at a time when a log holds an infinity
_CHUNK_ROWS = 100_000


def meta_path(path: str | Path) -> Path:
    """The sidecar JSON of a log CSV: ``run.csv`` -> ``run.meta.json`` (a name without
    ``.csv`` gets ``.meta.json`` appended)."""
    p = Path(path)
    stem = p.name[:-4] if p.name.lower().endswith(".csv") else p.name
    return p.with_name(stem + ".meta.json")


def check_csv_name(path: str | Path, flag: str = "csv file") -> Path:
    """``path`` unless its name is a sidecar's (``*.meta.json``: writing CSV there would
    replace another log's metadata); JointlabError naming ``flag`` otherwise."""
    p = Path(path)
    if p.name.lower().endswith(".meta.json"):
        raise JointlabError(f"{flag} {str(p)!r} is the name of a log's metadata sidecar "
                            f"(*.meta.json, beside its CSV); give a .csv name")
    return p


def write_floats(f: IO[str], data: np.ndarray) -> None:
    """Rows of ``data`` as CSV (17 significant digits: exact), an infinity as ``1e999``."""
    if not np.isinf(data).any():
        np.savetxt(f, data, fmt="%.17g", delimiter=",")
        return
    for i in range(0, len(data), _CHUNK_ROWS):
        buf = io.StringIO()
        np.savetxt(buf, data[i:i + _CHUNK_ROWS], fmt="%.17g", delimiter=",")
        f.write(buf.getvalue().replace("inf", INF_TEXT))  # numbers hold "inf" only so


def unit_of(name: str) -> str:
    """The unit of a log column: a standard column's, else the one its suffix names (e.g.
    ``current_a`` -> A, ``gear_deflection_rad`` -> rad), else ""."""
    if name in UNITS:
        return UNITS[name]
    for suffix, unit in SUFFIX_UNITS:
        if name.endswith(suffix):
            return unit
    return ""


def command_unit(command_name: str) -> str:
    """The unit a plant's ``command_name`` gives in brackets (``"motor current set point
    [A]"`` -> ``"A"``), else ``UNITS["u"]``."""
    head, sep, tail = command_name.rpartition("[")
    return tail.rstrip().rstrip("]").strip() if sep and tail.rstrip().endswith("]") \
        else UNITS["u"]


def command_limits(plant) -> list[float] | None:
    """A plant's ``command_limits()`` as log metadata: [low, high] in the units of ``u``
    (a list, as JSON gives it back), or None."""
    lim = plant.command_limits()
    return None if lim is None else [float(lim[0]), float(lim[1])]


def column_units(names: Iterable[str], command_name: str | None = None) -> dict[str, str]:
    """Each column's unit (``unit_of``), ``u`` in the unit of the plant's command
    (``command_unit``) when its ``command_name`` is given."""
    out = {n: unit_of(n) for n in names}
    if command_name is not None and "u" in out:
        out["u"] = command_unit(command_name)
    return out


@dataclass
class Log:
    """Equal-length float columns (``columns[name]`` -> 1-D array) and a metadata dict."""

    columns: dict[str, np.ndarray]
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        lengths = {len(v) for v in self.columns.values()}
        if len(lengths) > 1:
            raise JointlabError(f"log columns differ in length: {sorted(lengths)}")

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.columns[name]
        except KeyError:
            raise JointlabError(f"log has no column {name!r}; columns: "
                                f"{', '.join(self.columns)}") from None

    def __contains__(self, name: str) -> bool:
        return name in self.columns

    def __len__(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0

    @property
    def names(self) -> list[str]:
        return list(self.columns)

    def window(self, t0: float, t1: float) -> Log:
        """Rows with t0 <= t < t1 [s]."""
        t = self["t"]
        m = (t >= t0) & (t < t1)
        return Log({k: v[m] for k, v in self.columns.items()}, dict(self.meta))

    def to_csv(self, path: str | Path) -> Path:
        """Write the log: the CSV, then its sidecar JSON (``meta_path``: metadata and
        units), each atomically (a temporary file renamed into place); returns the CSV's
        path."""
        path = check_csv_name(path)
        names = list(self.columns)
        data = np.column_stack([np.asarray(self.columns[n], dtype=float) for n in names]) \
            if names else np.zeros((0, 0))
        with atomic_write(path, "w", encoding="utf-8", newline="\n") as f:
            f.write(",".join(names) + "\n")
            if len(data):
                write_floats(f, data)
        side = {"format": FORMAT, "version": VERSION, "csv": path.name,
                "units": column_units(names, self.meta.get("command")), "meta": self.meta}
        with atomic_write(meta_path(path), "w", encoding="utf-8", newline="\n") as f:
            f.write(json.dumps(side, indent=1, sort_keys=True, default=str) + "\n")
        return path

    @classmethod
    def from_csv(cls, path: str | Path) -> Log:
        """Read a CSV with a header row, its metadata from the sidecar JSON (``meta_path``)
        if there is one, else from a v1 ``# meta:`` line; other ``#`` lines before the
        header are comments. UTF-8, with or without a byte-order mark; a missing,
        unreadable or non-UTF-8 file raises a one-line JointlabError naming it."""
        path = check_input(path, "log file")
        try:
            log = cls._read_csv(path)
        except (OSError, UnicodeDecodeError) as e:
            raise read_error(path, e, "log file") from None
        side = meta_path(path)
        if side.is_file():
            log.meta = _read_sidecar(check_input(side, "log metadata file"))
        return log

    @classmethod
    def _read_csv(cls, path: Path) -> Log:
        meta: dict = {}
        header: list[str] | None = None
        rows: list[str] = []
        with path.open(encoding="utf-8-sig") as f:
            for line in f:
                s = line.strip()
                if not s:
                    continue
                if header is None and s.startswith("#"):
                    if s.startswith("# meta:"):
                        try:
                            meta = json.loads(s[len("# meta:"):])
                        except json.JSONDecodeError:
                            meta = {}
                        if not isinstance(meta, dict):  # not ours: a comment like any other
                            meta = {}
                    continue
                if header is None:
                    header = [h.strip() for h in s.split(",")]
                    continue
                rows.append(s)
        if header is None:
            raise JointlabError(f"{path.name}: no header row")
        if len(set(header)) != len(header):
            raise JointlabError(f"{path.name}: duplicate column names in header")
        if not rows:
            return cls({h: np.zeros(0) for h in header}, meta)
        try:
            data = np.loadtxt(rows, delimiter=",", dtype=float, ndmin=2)
        except ValueError as e:
            raise JointlabError(f"{path.name}: unreadable data row ({e})") from None
        if data.shape[1] != len(header):
            raise JointlabError(f"{path.name}: {data.shape[1]} values per row but "
                                f"{len(header)} names in the header")
        return cls({h: data[:, i].copy() for i, h in enumerate(header)}, meta)


def read_any(source: str | Path | Log) -> tuple[Log, str]:
    """A Log and its name for the errors: a ``Log`` as is, a ``.mcap`` file (the robot
    path's log) through ``jointlab.log.mcap.read_mcap``, anything else as CSV."""
    if isinstance(source, Log):
        return source, "log"
    if Path(source).suffix.lower() == ".mcap":
        from jointlab.log.mcap import read_mcap

        return read_mcap(source)[0], Path(source).name
    return Log.from_csv(source), getattr(source, "name", str(source))


def _read_sidecar(path: Path) -> dict:
    """The ``meta`` of a log's sidecar JSON; a broken one raises a one-line JointlabError."""
    side = read_json(path, "log metadata file", encoding="utf-8-sig")
    meta = side.get("meta", {}) if isinstance(side, dict) else None
    if not isinstance(meta, dict):
        raise JointlabError(f"log metadata file {path.name!r}: expected an object with "
                            "a \"meta\" object")
    return meta


def concat(logs: Iterable[Log]) -> Log:
    """Logs one after another (columns common to all)."""
    logs = list(logs)
    names = [n for n in logs[0].names if all(n in lg for lg in logs)]
    return Log({n: np.concatenate([lg[n] for lg in logs]) for n in names}, dict(logs[0].meta))
