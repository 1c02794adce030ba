"""``Param``: one ``--set`` key with its default, its doc and the one definition of its range.

Experiments declare their keys with it, and plants their options (``PlantSpec.options``);
a block that validates the same value uses the same bounds (a ``*_RANGE`` constant next to
the block, unpacked into both).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from jointlab.errors import JointlabError, shown

#: most values in one comma-separated list (``kind="floats"``): each value is a case, and
#: two lists multiply (32 x 32 = 1024 cases at most)
MAX_LIST = 32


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
    choices: tuple[str, ...] | Callable[[], list[str]] | None = None

    def allowed(self) -> str:
        """The allowed values, in words."""
        if self.kind == "str":
            ch = self.choices() if callable(self.choices) else self.choices
            return "one of " + ", ".join(ch or ())
        if self.kind == "bool":
            return "true or false"
        what = {"float": "a number", "int": "an integer",
                "floats": f"comma-separated numbers (at most {MAX_LIST})"}
        return f"{what[self.kind]} in [{self.lo:g}, {self.hi:g}]"

    def parse(self, value: Any) -> Any:
        """Check and convert a value (a string from the CLI or a Python value)."""
        bad = JointlabError(f"{self.name}={shown(value)} is not valid; expected "
                            f"{self.allowed()}")
        if self.kind == "str":
            ch = self.choices() if callable(self.choices) else self.choices
            if ch is not None and str(value) not in ch:
                raise bad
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
                vals = tuple(float(x) for x in items)
            except (TypeError, ValueError):
                raise bad from None
            if not vals or not all(math.isfinite(v) and self.lo <= v <= self.hi for v in vals):
                raise bad
            return vals
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise bad from None
        if not (math.isfinite(v) and self.lo <= v <= self.hi):
            raise bad
        if self.kind == "int":
            if v != int(v):
                raise bad
            return int(v)
        return v


__all__ = ["MAX_LIST", "Param"]
