"""Figures of a fit: its free-run simulation over the whole record against the data (the
held-out part marked) and the residuals, so that a bad fit can be seen."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jointlab.ident.logs import Record
from jointlab.ident.structured import StructuredModel

_ROWS = (("theta", "theta [rad]"), ("theta_dot", "theta_dot [rad/s]"), ("tau", "tau [N m]"))


def plot_free_run(m: StructuredModel, rec: Record, n_fit: int, path: str | Path,
                  title: str = "", t_max: float | None = None) -> Path:
    """Write a PNG (and SVG) of ``m``'s free run over ``rec`` (from its first measured
    state, driven by its u with the model's delay) against the measured theta,
    theta_dot, tau, and the residuals; the first ``n_fit`` samples were fitted, the rest
    (shaded) held out. ``t_max`` [s]: show only the first t_max seconds of each part
    (None: all). Returns the PNG's path."""
    import matplotlib.pyplot as plt

    from jointlab.figures import save_figure, use_agg

    use_agg()
    x = m.simulate(rec)
    t = rec.t - rec.t[0]
    t_split = t[min(n_fit, len(t) - 1)]
    fig, axes = plt.subplots(3, 2, figsize=(11, 7), sharex=True)
    show = np.ones(t.size, dtype=bool)
    if t_max is not None:  # the first t_max of the fitted part and of the held-out part
        show = (t <= t_max) | ((t >= t_split) & (t <= t_split + t_max))
    for i, (name, lab) in enumerate(_ROWS):
        y = getattr(rec, name)
        ax, axr = axes[i]
        ax.plot(t[show], y[show], ".", ms=1, color="0.5", label="measured")
        ax.plot(t[show], x[show, i], "-", lw=0.8, color="C0", label="model, free run")
        axr.plot(t[show], (y - x[:, i])[show], "-", lw=0.5, color="C3")
        ax.set_ylabel(lab)
        axr.set_ylabel(f"residual [{lab.split('[')[1]}")
        for a in (ax, axr):
            a.axvspan(t_split, t[-1], color="C2", alpha=0.08, lw=0)
            a.axvline(t_split, color="C2", lw=0.8)
            a.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="upper right")
    axes[0, 1].text(0.99, 0.95, "shaded: held out (validation)", transform=axes[0, 1].transAxes,
                    ha="right", va="top", fontsize=7, color="C2")
    axes[2, 0].set_xlabel("t [s]")
    axes[2, 1].set_xlabel("t [s]")
    fig.suptitle(f"{title} ({m.method}, delay {m.delay} samples)", fontsize=9)
    return save_figure(fig, path)


__all__ = ["plot_free_run"]
