"""Identification from logged data (reads logs; never imports control code).

- ``logs``: load and check a record (required columns, uniform time, no NaN, length).
- ``frequency``: H1 frequency response from Welch spectra with coherence, closed-loop form.
- ``structured``: the paper's structured discrete model (I, k_g, d1, d2, a^2 d3, a k).
- ``arx``: unstructured state-space and ARX fits, for comparison.
- ``static``: gravity model from holds, K_od from a drop, inertia.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from jointlab.ident.logs import Record, load_log

__all__ = ["Record", "load_log"]


def __getattr__(name: str) -> Any:
    """``Record`` and ``load_log`` on first use (the command's parser imports
    ``jointlab.cli.identify``, and ``--help`` needs no numpy)."""
    if name in __all__:
        from jointlab.ident import logs

        return getattr(logs, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
