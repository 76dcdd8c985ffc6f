"""Figures: tracked paths against the reference (paper Fig. 3 style)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from cotransport.checks import FloatArray
from cotransport.extras import requires_extra

with requires_extra("plots", "figures"):
    import matplotlib

    matplotlib.use("Agg")  # files only, no display

    import matplotlib.pyplot as plt


def plot_paths(
    path: Path,
    nominal: FloatArray,
    tracked: Mapping[str, FloatArray],
    title: str,
) -> Path:
    """x-y and x-z views of the nominal trajectory and each algorithm's EE paths.

    Args:
        path: PNG file to write.
        nominal: (T, 6) the nominal reference r̃.
        tracked: algorithm -> (trials, T, 6) EE paths, drawn as dot clouds.
        title: Figure title.
    """
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for ax, (j, label) in zip(axes, [(1, "y [m]"), (2, "z [m]")], strict=True):
        for name, poses in tracked.items():
            ax.scatter(poses[..., 0].ravel(), poses[..., j].ravel(), s=1, alpha=0.3, label=name)
        ax.plot(nominal[:, 0], nominal[:, j], "k--", lw=1, label="nominal r̃")
        ax.set_xlabel("x [m]")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_aspect("equal", adjustable="datalim")
    axes[0].legend(markerscale=8, fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_trajectories(path: Path, trajectories: Mapping[str, FloatArray]) -> Path:
    """One column per trajectory (T, 6): its x-y and x-z views, the start marked."""
    fig, axes = plt.subplots(2, len(trajectories), figsize=(4.5 * len(trajectories), 7))
    axes = axes.reshape(2, -1)
    for col, (name, poses) in enumerate(trajectories.items()):
        for row, (j, label) in enumerate([(1, "y [m]"), (2, "z [m]")]):
            ax = axes[row, col]
            ax.plot(poses[:, 0], poses[:, j], lw=1.2)
            ax.plot(poses[:1, 0], poses[:1, j], "go", label="start")
            ax.set_xlabel("x [m]")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        axes[0, col].set_aspect("equal", adjustable="datalim")
        axes[0, col].set_title(name)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
