"""``Param``: one ``--set`` key with its default, its doc and the one definition of its range.

Experiments declare their keys with it, and plants their options (``PlantSpec.options``);
a block that validates the same value uses the same bounds (a ``*_RANGE`` constant next to
the block, unpacked into both).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from jointlab.errors import JointlabError, shown

#: the ``--set sensing=`` values (``jointlab.sensing``): realistic (the plant record's
#: sensors) or ideal (the plant's measurement as it is: perfect on the hydraulic plants);
#: here, without numpy, for the command's parser
SENSING_CHOICES = ("realistic", "ideal")

#: most values in one comma-separated list (``kind="floats"``): each value is a case, and
#: two lists multiply (32 x 32 = 1024 cases at most)
MAX_LIST = 32

#: name suffix of each unit a key's doc names (``[N m/rad]``): a key of a physical quantity
#: ends in it (``hold_s``, ``omega_des_rad_s``), a table column of a gain gets it appended
#: (``k_pos`` -> ``k_pos_nm_per_rad``); "-" (a ratio) and units not listed give none
UNIT_SUFFIXES = {
    "s": "s", "rad": "rad", "rad/s": "rad_s", "rad/s^2": "rad_s2", "Hz": "hz", "m": "m",
    "m/s": "m_s", "N": "n", "N m": "nm", "kg": "kg", "N/m": "n_per_m", "N m/rad": "nm_per_rad",
    "N m s/rad": "nm_s_per_rad", "kg m^2": "kgm2", "valve units": "valve",
    "valve units/N m": "valve_per_nm", "valve units/(rad/s)": "valve_per_rad_s",
    "A/(N m)": "a_per_nm", "A/(N m s)": "a_per_nm_s", "A s/(N m)": "a_s_per_nm",
}

#: The naming rule of ``--set`` keys (README, "Keys"): a key of a physical quantity (angle,
#: speed, torque, force, time, frequency, mass, inertia, length, stiffness, an excitation's
#: peak ...) ends in its unit's suffix (``UNIT_SUFFIXES``: ``step_rad``, ``hold_s``,
#: ``omega_des_rad_s``, ``tau_des_nm``, ``amplitude_valve``); a controller gain keeps the
#: papers' symbol (its unit depends on the loop: valve units on the hydraulic servo, A/(N m)
#: on the electric LLTC) and its doc names the unit, which ``list -v``, the errors and a
#: table's column (``Param.column``) show; a ratio, count or seed (unit ``-`` or none) and a
#: choice carry none. ``naming_problem`` checks it; ``Experiment`` refuses a key that breaks it.
GAIN_KEYS = frozenset({"k_pos", "k_vel", "k_torque", "k_od", "k_d", "kd_max", "kd_ref", "kp",
                       "ki", "kdt"})

#: keys renamed to follow the rule: old name -> the new names (an experiment has one of them)
RENAMED = {"omega_des": ("omega_des_rad_s",), "tau_des": ("tau_des_nm",),
           "amplitude": ("amplitude_valve", "amplitude_nm")}
_UNIT = re.compile(r"\[([^\[\]]*)\]")


@dataclass(frozen=True)
class Param:
    """One ``--set`` key: a float in [lo, hi], an int, a bool or one of ``choices``.

    ``choices`` may be a callable returning the allowed strings (e.g. registered plants).
    """

    name: str
    default: Any
    doc: str
    lo: float = -math.inf
    hi: float = math.inf
    kind: str = "float"  # float | int | str | bool | floats (comma-separated list)
    choices: tuple[str, ...] | Callable[[], Sequence[str]] | None = None

    @property
    def unit(self) -> str:
        """The unit the doc names last in brackets (``[N m/rad]`` -> ``N m/rad``), else ""."""
        found = _UNIT.findall(self.doc)
        return found[-1].strip() if found else ""

    @property
    def column(self) -> str:
        """The key's name in a table: with its unit's suffix unless the name ends in it
        (``k_pos`` -> ``k_pos_nm_per_rad``, ``hold_s`` stays); a ratio keeps its name."""
        suffix = UNIT_SUFFIXES.get(self.unit, "")
        if not suffix or self.name.endswith("_" + suffix):
            return self.name
        return f"{self.name}_{suffix}"

    @property
    def dimensional(self) -> bool:
        """Whether the key is a physical quantity with a unit (not a ratio ``[-]``, a count, a
        seed, a choice, text or a switch)."""
        return self.kind in ("float", "int", "floats") and self.unit not in ("", "-")

    def allowed(self) -> str:
        """The allowed values, in words."""
        if self.kind == "str":
            ch = self.choices() if callable(self.choices) else self.choices
            also = getattr(ch, "also", "")  # e.g. plants: "or a model file ..."
            if not ch:  # free text (a path, a list of names): the doc says what it takes
                return "text" + (f", {also}" if also else "")
            return "one of " + ", ".join(ch) + (f", {also}" if also else "")
        if self.kind == "bool":
            return "true or false"
        what = {"float": "a number", "int": "an integer",
                "floats": f"comma-separated numbers (at most {MAX_LIST})"}
        lo, hi = _bound(self.lo, self.kind), _bound(self.hi, self.kind)
        return f"{what[self.kind]} in [{lo}, {hi}]"

    def parse(self, value: Any) -> Any:
        """Check and convert a value (a string from the CLI or a Python value)."""
        unit = f" ({self.unit})" if self.dimensional else ""
        bad = JointlabError(f"{self.name}={shown(value)} is not valid; expected "
                            f"{self.allowed()}{unit}")
        if self.kind == "str":
            ch = self.choices() if callable(self.choices) else self.choices
            if ch is not None and str(value) not in ch:
                raise JointlabError(f"{self.name}={shown(value)} is not valid"
                                    f"{did_you_mean(str(value), ch)}; expected "
                                    f"{self.allowed()}")
            return str(value)
        if self.kind == "bool":
            s = str(value).strip().lower()
            if s in ("1", "true", "yes", "on"):
                return True
            if s in ("0", "false", "no", "off"):
                return False
            raise bad
        if self.kind == "floats":
            items = value if isinstance(value, (list, tuple)) else str(value).split(",")
            if len(items) > MAX_LIST:
                raise JointlabError(f"{self.name}: {len(items)} values; a list takes at most "
                                    f"{MAX_LIST}")
            try:
                vals = tuple(plain_float(x) for x in items)
            except (TypeError, ValueError):
                raise bad from None
            if not vals or not all(math.isfinite(v) and self.lo <= v <= self.hi for v in vals):
                raise bad
            return vals
        try:
            v = plain_float(value)
        except (TypeError, ValueError):
            raise bad from None
        if not (math.isfinite(v) and self.lo <= v <= self.hi):
            raise bad
        if self.kind == "int":
            if v != int(v):
                raise bad
            return int(v)
        return v


def naming_problem(p: Param) -> str:
    """Where key ``p`` breaks the naming rule (``GAIN_KEYS``' comment), what is wrong; else
    "". A number's doc names its unit (``[-]`` for a ratio; a count or seed, an integer, may
    name none), so that no key escapes the rule by leaving its unit out."""
    if p.kind in ("float", "floats") and not p.unit:
        return f"key {p.name!r}: its doc must name its unit ([-] for a ratio)"
    if p.name in GAIN_KEYS or not p.dimensional:
        return ""
    suffix = UNIT_SUFFIXES.get(p.unit)
    if suffix is None:
        return (f"key {p.name!r}: its unit [{p.unit}] has no name suffix "
                f"(jointlab.params.UNIT_SUFFIXES)")
    if not p.name.endswith("_" + suffix):
        return f"key {p.name!r} [{p.unit}] must end in its unit's suffix '_{suffix}'"
    return ""


def unknown_key(key: str, experiment: str, keys: Sequence[str]) -> JointlabError:
    """The error for a key experiment ``experiment`` (keys ``keys``) does not take: a renamed
    key names its new name (``RENAMED``), any other lists the valid keys."""
    new = [k for k in RENAMED.get(str(key), ()) if k in keys]
    if new:
        return JointlabError(f"{key}: renamed to {new[0]} (the key of a physical quantity "
                             f"names its unit)")
    return JointlabError(f"unknown key {shown(key)} for {experiment}"
                         f"{did_you_mean(str(key), keys)}; valid keys: {', '.join(keys)}")


def plain_float(value: object) -> float:
    """``float(value)``, but a text must be ASCII (``float`` also takes other scripts'
    digits, e.g. Arabic-Indic) and must not underflow to 0 (``1e-400``); ValueError
    otherwise."""
    if isinstance(value, str):
        text = value.strip()
        if not text.isascii():
            raise ValueError(f"{value!r}: digits must be ASCII 0-9")
        v = float(text)
        mantissa = text.lower().split("e")[0]
        if v == 0.0 and any(c in "123456789" for c in mantissa):
            raise ValueError(f"{value!r} underflows to 0")
        return v
    return float(value)  # type: ignore[arg-type]


def _bound(v: float, kind: str) -> str:
    """A range bound in words: an int key's as an integer (2147483647, not 2.14748e+09)."""
    if kind == "int" and math.isfinite(v) and v == int(v):
        return str(int(v))
    return f"{v:g}"


def did_you_mean(word: str, options: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` for the option closest to a misspelled ``word``, else ""."""
    import difflib

    close = difflib.get_close_matches(str(word), list(options), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


__all__ = ["GAIN_KEYS", "MAX_LIST", "RENAMED", "UNIT_SUFFIXES", "Param", "did_you_mean",
           "naming_problem", "unknown_key"]
