"""PNG plots of evaluation results (matplotlib, Agg backend; files written atomically)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from radar_lidar_loc.atomic_files import save_figure


def plot_errors_over_time(path: str | Path, series: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
                          title: str = "") -> None:
    """series: name -> (time s, translation error m, rotation error deg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for name, (t, et, er) in series.items():
        a.plot(t, et, label=name, lw=1)
        b.plot(t, er, label=name, lw=1)
    a.set_ylabel("translation error (m)")
    b.set_ylabel("rotation error (deg)")
    b.set_xlabel("time (s)")
    a.set_yscale("symlog", linthresh=1.0)
    b.set_yscale("symlog", linthresh=1.0)
    a.legend()
    a.set_title(title)
    fig.tight_layout()
    save_figure(fig, Path(path), dpi=90)


def plot_trajectories(path: str | Path, truth: np.ndarray, estimates: dict[str, np.ndarray], title: str = "") -> None:
    """Top view (map frame, x right, y up) of ground truth and estimates, each (N, 3)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # Equal axes with a margin; the figure takes the drive's aspect (within limits) so a long
    # straight drive is not squeezed into a thin line.
    lo, hi = truth[:, :2].min(axis=0), truth[:, :2].max(axis=0)
    span = np.maximum(hi - lo, 1.0)
    pad = 0.15 * span.max()
    aspect = float(np.clip((span[1] + 2 * pad) / (span[0] + 2 * pad), 0.35, 2.0))
    fig, ax = plt.subplots(figsize=(9, 9 * aspect + 1.0))
    ax.plot(truth[:, 0], truth[:, 1], "k-", lw=2, label="ground truth")
    for name, p in estimates.items():
        if len(p):
            ax.plot(p[:, 0], p[:, 1], lw=1, label=name)
    ax.set_aspect("equal", adjustable="datalim")
    ax.margins(0.05)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="best", framealpha=0.8)
    ax.set_title(title)
    fig.tight_layout()
    save_figure(fig, Path(path), dpi=90)
