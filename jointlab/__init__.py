"""jointlab: joint-level torque control of humanoid robot joints (SI units throughout)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from jointlab.signals import Command, JointState, Reference

__all__ = ["Command", "JointState", "Reference", "__version__"]
__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    """The signal types on first use (``jointlab --help`` imports the package, not numpy)."""
    if name in ("Command", "JointState", "Reference"):
        from jointlab import signals

        return getattr(signals, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
