"""A PNG of a whole map store (optionally beside a reference raster), for docs and reports."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from radar_lidar_loc.atomic_files import save_figure
from radar_lidar_loc.mapping.store import MapStore


def write_map_png(store: MapStore, out_png: str | Path, resolution_m: float = 0.5,
                  reference: tuple[np.ndarray, float] | None = None, title: str = "built map",
                  reference_title: str = "ground truth") -> Path:
    """Plot the whole map (north-up, map-frame metres, keyframe path in red) to `out_png`.

    `reference` = (raster (H, W) with row i at y = (i + 0.5) res and column j at x = (j + 0.5) res
    from the map origin, res): drawn beside it over the same extent.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    full = store.full_map(resolution_m)
    img = np.where(full.data < 0, np.nan, full.data.astype(np.float32) / 100.0)
    extent = (full.origin_x, full.origin_x + full.width * full.resolution_m,
              full.origin_y, full.origin_y + full.height * full.resolution_m)
    n = 2 if reference is not None else 1
    fig, axes = plt.subplots(1, n, figsize=(7 * n, 7), squeeze=False)
    ax = axes[0, 0]
    cmap = plt.get_cmap("gray_r").copy()
    cmap.set_bad("#dde6f0")  # no tile: unknown
    ax.imshow(img, origin="lower", extent=extent, cmap=cmap, vmin=0, vmax=1, interpolation="nearest")
    try:
        _, poses, _ = store.keyframes()
    except Exception:  # noqa: BLE001 - a map without keyframes is still worth drawing
        poses = None
    if poses is not None:
        ax.plot(poses[:, 0], poses[:, 1], "r-", lw=0.8, alpha=0.6, label="mapping drive")
        ax.legend(loc="upper right", fontsize=8)
    ax.set_title(f"{title} ({len(store.tile_ids)} tiles of {store.grid.tile_size_m:g} m)")
    ax.set_xlabel("x (m, map)")
    ax.set_ylabel("y (m, map)")
    if reference is not None:
        raster, rres = reference
        i0 = max(0, int(extent[2] / rres))
        i1 = min(raster.shape[0], int(np.ceil(extent[3] / rres)))
        j0 = max(0, int(extent[0] / rres))
        j1 = min(raster.shape[1], int(np.ceil(extent[1] / rres)))
        crop = raster[i0:i1, j0:j1].astype(np.float32)
        f = max(1, int(round(full.resolution_m / rres)))  # max-pool like the map, so thin walls show
        if f > 1:
            h, w = crop.shape[0] // f, crop.shape[1] // f
            crop = crop[: h * f, : w * f].reshape(h, f, w, f).max(axis=(1, 3))
            i1, j1 = i0 + h * f, j0 + w * f
        ax2 = axes[0, 1]
        ax2.imshow(crop, origin="lower", extent=(j0 * rres, j1 * rres, i0 * rres, i1 * rres), cmap="gray_r",
                   vmin=0, vmax=1, interpolation="nearest")
        ax2.set_xlim(extent[0], extent[1])
        ax2.set_ylim(extent[2], extent[3])
        if poses is not None:
            ax2.plot(poses[:, 0], poses[:, 1], "r-", lw=0.8, alpha=0.6)
        ax2.set_title(reference_title)
        ax2.set_xlabel("x (m, map)")
    fig.tight_layout()
    out_png = Path(out_png)
    save_figure(fig, out_png, dpi=110)
    return out_png
