"""Pictures of limb runs: joint traces per joint, and a stick figure of the limb at several
instants with the contact point and the force on it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from jointlab.figures import save_figure
from jointlab.limbs.loop import joint_array
from jointlab.log import Log

#: world axes of the two views of a stick figure: (horizontal, vertical) index pairs
VIEWS = {"x-z (side)": (0, 2), "y-z (front)": (1, 2)}


def plot_joint_traces(lg: Log, joints: tuple[str, ...], path: Path, title: str) -> Path:
    """Per joint one row: theta and its reference [rad], theta_dot [rad/s], tau and tau_des
    [N m]."""
    import matplotlib.pyplot as plt

    n = len(joints)
    fig, axes = plt.subplots(n, 3, sharex=True, figsize=(11, 1.5 * n + 0.8), squeeze=False)
    t = lg["t"]
    for i, j in enumerate(joints):
        a = axes[i]
        a[0].plot(t, lg[f"{j}_theta_rad"], lw=1.0)
        a[0].plot(t, lg[f"{j}_theta_ref_rad"], "--", lw=0.8)
        a[1].plot(t, lg[f"{j}_theta_dot_rad_s"], lw=1.0)
        a[1].plot(t, lg[f"{j}_theta_dot_ref_rad_s"], "--", lw=0.8)
        a[2].plot(t, lg[f"{j}_tau_nm"], lw=1.0, label="tau")
        a[2].plot(t, lg[f"{j}_tau_des_nm"], "--", lw=0.8, label="tau_des")
        a[0].set_ylabel(j, fontsize=7)
        for ax in a:
            ax.grid(True, alpha=0.3)
            ax.tick_params(labelsize=7)
    for ax, name in zip(axes[0], ("theta [rad]", "theta_dot [rad/s]", "tau [N m]"),
                        strict=True):
        ax.set_title(name, fontsize=8)
    axes[0][2].legend(fontsize=6)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)


def plot_stick_figure(lg: Log, robot: Any, path: Path, title: str, instants: int = 5,
                      tip: tuple[str, tuple[float, float, float]] | None = None) -> Path:
    """The limb (joint origins joined, from the logged angles and the controller's model) at
    ``instants`` times, two views; the contact point and its force (arrow, 1 cm per N up to
    140 N) where the log has one."""
    import matplotlib.pyplot as plt

    model = robot.model()
    joints = robot.joints
    th = joint_array(lg, joints, "theta_rad")
    t = lg["t"]
    ks = np.linspace(0, len(t) - 1, instants).astype(int)
    links = [j.child for j in robot.description.joints]
    fig, axes = plt.subplots(1, len(VIEWS), figsize=(10, 5))
    colors = plt.get_cmap("viridis")(np.linspace(0, 0.9, instants))
    for ax, (view, (h, v)) in zip(axes, VIEWS.items(), strict=True):
        for c, k in zip(colors, ks, strict=True):
            q = th[:, k]
            pts = [np.zeros(3)] + [model.point(lk, np.zeros(3), q) for lk in links]
            if tip is not None:
                pts.append(model.point(tip[0], np.asarray(tip[1]), q))
            p = np.array(pts)
            ax.plot(p[:, h], p[:, v], "-o", color=c, ms=3, lw=1.5, label=f"t = {t[k]:.2f} s")
            f = np.array([lg[f"contact_f{a}_n"][k] for a in "xyz"]) if "contact_fx_n" in lg \
                else np.zeros(3)
            if np.linalg.norm(f) > 0:
                x = np.array([lg[f"contact_{a}_m"][k] for a in "xyz"])
                d = f / np.linalg.norm(f) * min(np.linalg.norm(f), 140.0) * 0.01
                ax.plot(x[h], x[v], "x", color="red")
                ax.annotate("", xy=(x[h] + d[h], x[v] + d[v]), xytext=(x[h], x[v]),
                            arrowprops={"arrowstyle": "->", "color": "red"})
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(view, fontsize=9)
        ax.set_xlabel(f"{'xyz'[h]} [m]")
        ax.set_ylabel(f"{'xyz'[v]} [m]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(title + " (red: contact point and force, 1 cm per N)", fontsize=10)
    return save_figure(fig, path)


def _tip(robot: Any) -> tuple[str, tuple[float, float, float]]:
    """The end of the drawn limb: the record's hand or foot frame, else twice the last
    link's centre of mass."""
    for name in ("hand_tcp", "foot"):
        f = robot.frame(name)
        if f is not None:
            return f[0], tuple(f[1])
    last = robot.description.joints[-1]
    c = 2.0 * robot.model().joint_com(last.name)
    return last.child, (float(c[0]), float(c[1]), float(c[2]))


def limb_plot(robot_of: Any, cases: tuple[str, ...] | None = None):
    """An experiment's ``plot``: joint traces and a stick figure of each limb log (or of
    ``cases``)."""

    def plot(p: dict, logs: dict[str, Log], metrics: dict, out_dir: Path, name: str
             ) -> list[Path]:
        robot = robot_of(p)
        out = []
        for label, lg in logs.items():
            if (cases is not None and label not in cases) or "joints" not in lg.meta:
                continue
            joints = tuple(lg.meta["joints"])
            out.append(plot_joint_traces(lg, joints, out_dir / f"{name}_{label}_joints.png",
                                         f"{name}: {label}, joint traces"))
            if joints == robot.joints:
                out.append(plot_stick_figure(lg, robot, out_dir / f"{name}_{label}_limb.png",
                                             f"{name}: {label}", tip=_tip(robot)))
        return out

    return plot
