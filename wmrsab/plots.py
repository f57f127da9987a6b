"""Figures in the manner of the paper's Figs 4-8 (PNG, non-interactive backend)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Protocol

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from wmrsab.simulate import Result


class Run(Protocol):
    """What a figure needs of a run (a Result, a MuJoCo run, a comparison run)."""

    t: np.ndarray

    @property
    def q(self) -> np.ndarray: ...

    @property
    def q_ref(self) -> np.ndarray: ...

    def __getitem__(self, name: str) -> np.ndarray: ...


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def path_xy(results: Sequence[Run], labels: Sequence[str], path: Path, title: str) -> Path:
    """Fig 4 / Fig 8: reference and real paths in the XY plane."""
    fig, ax = plt.subplots(figsize=(6, 6))
    ref = results[0]
    ax.plot(ref.q_ref[:, 0], ref.q_ref[:, 1], "k--", lw=1.5, label="reference")
    for r, lab in zip(results, labels):
        ax.plot(r.q[:, 0], r.q[:, 1], lw=1.2, label=lab)
        ax.plot(r.q[0, 0], r.q[0, 1], "o", ms=4, color=ax.lines[-1].get_color())
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title)
    return _save(fig, path)


def _series(r: Run, names: Sequence[str], ylabels: Sequence[str], path: Path, title: str) -> Path:
    fig, axes = plt.subplots(len(names), 1, figsize=(7, 1.9 * len(names)), sharex=True)
    for ax, name, lab in zip(axes, names, ylabels):
        ax.plot(r.t, r[name], lw=1)
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title(title)
    return _save(fig, path)


def paper_figures(r: Run, out: Path, prefix: str = "") -> list[Path]:
    """Figs 4-7 analogues of one run."""
    out.mkdir(parents=True, exist_ok=True)
    files = [path_xy([r], ["robot"], out / f"{prefix}fig4_path.png", "Tracking performance (Fig 4)")]
    files.append(
        _series(
            r,
            ["e_p1", "e_p2", "e_p3"],
            ["e_p1 (m)", "e_p2 (m)", "e_p3 (rad)"],
            out / f"{prefix}fig5_posture_error.png",
            "Posture tracking error (17) (Fig 5)",
        )
    )
    files.append(
        _series(
            r,
            ["e1", "e2", "edot1", "edot2"],
            ["e_1 (m)", "e_2 (rad)", "ė_1 (m/s)", "ė_2 (rad/s)"],
            out / f"{prefix}fig6_task_errors.png",
            "Task-space errors e, ė (Fig 6)",
        )
    )
    files.append(
        _series(
            r,
            ["U1", "U2"],
            ["U_1 left (V)", "U_2 right (V)"],
            out / f"{prefix}fig7_voltages.png",
            "Control efforts (63) (Fig 7)",
        )
    )
    return files


def figures(r: Result, out: Path, prefix: str = "") -> list[Path]:
    """Figs 4-7 analogues and the diagnostics of one run."""
    files = paper_figures(r, out, prefix)
    files.append(
        _series(
            r,
            ["V_k", "V3_track"],
            ["V_k", "V3 (tracking part)"],
            out / f"{prefix}lyapunov.png",
            "Lyapunov functions along the run",
        )
    )
    fig, axes = plt.subplots(2, 1, figsize=(7, 4), sharex=True)
    for i, ax in enumerate(axes, start=1):
        ax.plot(r.t, r[f"H{i}"], lw=1, label=f"true H_{i} = U_{i} - ḧ_{i}")
        ax.plot(r.t, r[f"H_hat{i}"], lw=1, ls="--", label=f"estimate Ĥ_{i}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title("Lumped dynamics H (35) and its Taylor estimate (42)")
    files.append(_save(fig, out / f"{prefix}H_vs_estimate.png"))
    return files


def comparison_figure(
    proposed: Run, other: Run, other_label: str, error_names: Sequence[str], path: Path, title: str
) -> Path:
    """Figs 11 / 12: both paths against the reference, and the posture errors over time."""
    fig = plt.figure(figsize=(11, 5))
    ax = fig.add_subplot(1, 2, 1)
    ax.plot(proposed.q_ref[:, 0], proposed.q_ref[:, 1], "k--", lw=1.5, label="reference")
    ax.plot(proposed.q[:, 0], proposed.q[:, 1], lw=1.2, label="proposed (motor plant)")
    ax.plot(other.q[:, 0], other.q[:, 1], lw=1.2, label=f"{other_label} (torque plant)")
    ax.plot(proposed.q[0, 0], proposed.q[0, 1], "ko", ms=4)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title)
    for k, name in enumerate(error_names):
        axk = fig.add_subplot(len(error_names), 2, 2 * k + 2)
        axk.plot(proposed.t, proposed[name], lw=1, label="proposed")
        axk.plot(other.t, other[name], lw=1, label=other_label)
        axk.set_ylabel(name)
        axk.grid(alpha=0.3)
        if k == 0:
            axk.legend(fontsize=8)
    fig.axes[-1].set_xlabel("t (s)")
    return _save(fig, path)
