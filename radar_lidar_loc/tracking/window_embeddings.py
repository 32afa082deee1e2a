"""Map windows embedded once per map, for verification (issue 18: a verified global answer in a
quarter second).

Verifying a global answer matches one scan at up to 15 places; each place needs the tracking
network's embedding of the map window there, and those network passes were most of a
verification's time (docs/performance.md, "Verification"). The places are the map's keyframes
(a hypothesis puts the radar at a keyframe's position, turned by the descriptor's relative yaw),
so their windows can be embedded before the query. `WindowEmbeddings` holds windows at anchors
chosen along the keyframe trajectory (a keyframe becomes an anchor when no anchor lies within half
the reach below of it): each is embedded at `px` pixels and kept as its central `window_px`
crop, float16, channels last, so the crop's features near its edge have the context of the wider
window.

A radar pose may use an anchor's window (`lookup`) when the matcher's own re-anchoring rule says
a `window_px` window at the anchor serves it (`Matcher.within_reach`: (window_px - fft_px) / 2 - 1
pixels per axis, at most `reanchor_distance_m`, and `reanchor_yaw_deg`, the rotation the network
was trained to see between a scan and its window). A search canvas anywhere in that reach then
lies at least (px - window_px) / 2 pixels deeper inside the embedded window than the canvas of
the `window_px` window centred on the place that verification otherwise fetches. Other poses (a
place whose yaw differs more, off the keyframe trajectory) fetch and embed their own window.

Each anchor's window is embedded the first time a lookup needs it (or by `embed_all`, which the
nodes call at start-up for maps of up to `EAGER_ANCHORS` anchors) and cached in the map store:
`keyframes/windows_<hash>_<px>px/index.json` (anchors and what the windows are made from: the
network's weights hash, the map metadata's hash, sizes, resolution, map-window settings) and one
`<i>.npy` per anchor (memory-mapped on load); a cache that does not match is rebuilt, a read-only
map keeps its windows in this process only. `VerificationWindows` is what one verification looks
windows up in: these, then the windows it embedded for its earlier places.

Frames: anchors are radar poses in `map` (x, y m, yaw rad), windows in the BEV convention (row 0
forward, column 0 left).
"""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import asdict
from pathlib import Path

import numpy as np

from radar_lidar_loc.atomic_files import atomic_path
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.tracking.matcher import MapSide

LAYOUT = 1  # bump when the cached arrays change meaning
# Start-up embeds every window of a map with at most this many anchors (~30 ms each on one
# thread of the 2-core machine: ~8 s, about 2 km of urban keyframe trajectory); larger maps
# embed each on first use.
EAGER_ANCHORS = 256


class WindowEmbeddings:
    """Embedded map windows at anchors (module docstring); build with `for_map`.

    anchors: (K, 3) radar poses (x m, y m, yaw rad) in `map`; px: the embedded width; size_px:
    the kept crop's width (`window_px`); directory: the cache folder (None: in memory only);
    embedded: windows embedded by this process (not read from the cache); used: windows served.
    """

    def __init__(self, scan_matcher, anchors: np.ndarray, px: int, window_px: int, directory: Path | None) -> None:
        self.scan_matcher = scan_matcher
        self.anchors = np.asarray(anchors, dtype=np.float64).reshape(-1, 3)
        self.px, self.size_px = int(px), int(window_px)
        self.directory = directory
        self._windows: dict[int, np.ndarray] = {}
        self.embedded = 0
        self.used = 0

    def __len__(self) -> int:
        return len(self.anchors)

    def lookup(self, radar_pose: Pose2) -> tuple[MapSide, Pose2] | None:
        """The window of the nearest anchor that serves `radar_pose`, as the matcher's `MapSide`
        with its anchor, or None."""
        if not len(self.anchors):
            return None
        a = self.anchors
        dx, dy = radar_pose.x - a[:, 0], radar_pose.y - a[:, 1]
        order = np.argsort(dx * dx + dy * dy)
        m = self.scan_matcher.matcher
        for k in order[:8]:  # the nearest few: a farther anchor is out of reach anyway
            anchor = Pose2(*a[k])
            if m.within_reach(anchor, self.size_px, radar_pose):
                hwc = np.asarray(self.window(int(k)), dtype=np.float32)
                self.used += 1
                if hwc.shape[-1] == 1:  # one channel: a plane, as `channels_last` gives it
                    hwc = np.ascontiguousarray(hwc[..., 0])
                return MapSide.of_channels_last(hwc, precomputed=True), anchor
        return None

    def window(self, k: int) -> np.ndarray:
        """Anchor k's window, (size_px, size_px, C) float16: kept, read from the cache, or embedded."""
        hit = self._windows.get(k)
        if hit is not None:
            return hit
        path = self.directory / f"{k}.npy" if self.directory is not None else None
        if path is not None and path.is_file():
            try:
                w = np.load(path, mmap_mode="r", allow_pickle=False)
                if w.dtype == np.float16 and w.ndim == 3 and w.shape[:2] == (self.size_px, self.size_px):
                    self._windows[k] = w
                    return w
            except (OSError, ValueError):
                pass  # unreadable: embedded again and rewritten
        sm = self.scan_matcher
        e = sm.matcher.embed_window(sm.window(Pose2(*self.anchors[k]), self.px))  # (C, px, px)
        c0 = (self.px - self.size_px) // 2
        w = np.ascontiguousarray(np.moveaxis(e[:, c0:c0 + self.size_px, c0:c0 + self.size_px], 0, -1), np.float16)
        self.embedded += 1
        # A window over a tile the store found unreadable (read as unknown area) is kept for this
        # process only: cached, it would outlive the tile's repair.
        if path is not None and not getattr(sm.map.source, "bad_tiles", None):
            try:
                with atomic_path(path) as tmp:
                    np.save(tmp, w, allow_pickle=False)
                # Read back as a memory map, as a later process would: its pages are shared
                # with the page cache and come into this process only where a lookup reads them.
                w = np.load(path, mmap_mode="r", allow_pickle=False)
            except (OSError, ValueError):
                self.directory = None  # read-only map: the rest stay in memory too
        self._windows[k] = w
        return w

    def embed_all(self) -> int:
        """Embed (or read) every anchor's window now; returns how many were embedded."""
        before = self.embedded
        for k in range(len(self.anchors)):
            self.window(k)
        return self.embedded - before

    @staticmethod
    def choose_anchors(keyframe_poses: np.ndarray, reach_m: float, yaw_deg: float) -> np.ndarray:
        """(K, 3) keyframe poses -> the anchors (a subset, in keyframe order): a keyframe becomes
        one when no anchor so far lies within reach_m / 2 per axis and yaw_deg / 2 of it, so that
        every keyframe (and a place near one, turned a little) is well inside some anchor's reach."""
        out: list[np.ndarray] = []
        for p in np.asarray(keyframe_poses, dtype=np.float64).reshape(-1, 3):
            near = False
            for a in out:
                c, s = math.cos(a[2]), math.sin(a[2])
                dx, dy = p[0] - a[0], p[1] - a[1]
                dyaw = abs((p[2] - a[2] + math.pi) % (2 * math.pi) - math.pi)
                if (max(abs(c * dx + s * dy), abs(-s * dx + c * dy)) <= reach_m / 2
                        and dyaw <= math.radians(yaw_deg) / 2):
                    near = True
                    break
            if not near:
                out.append(p)
        return np.array(out, dtype=np.float64).reshape(-1, 3)

    @classmethod
    def for_map(cls, store, scan_matcher, px: int, window_px: int) -> WindowEmbeddings | None:
        """The windows of `store` (a `MapStore`: keyframes, metadata hash) for `scan_matcher`
        (`ScanMatcher`), their anchors from the store's cache or chosen now (nothing is embedded
        yet); None for an embedder without network weights (its windows cost nothing to embed)
        or a map source without keyframes."""
        net = getattr(scan_matcher.embedder, "net", None)
        weights = str(getattr(net, "source_hash", "") or "")
        if not weights or not hasattr(store, "keyframes") or not hasattr(store, "meta_sha") or px <= window_px:
            return None
        cfg = scan_matcher.cfg
        reach_m = min(cfg.reanchor_distance_m, ((window_px - cfg.fft_px) // 2 - 1) * cfg.resolution_m)
        if reach_m <= 0:
            return None
        record = {"layout": LAYOUT, "weights_sha256_16": weights, "map_meta_sha": str(store.meta_sha),
                  "px": int(px), "window_px": int(window_px), "resolution_m": float(cfg.resolution_m),
                  "reach_m": reach_m, "yaw_deg": float(cfg.reanchor_yaw_deg), "map_window": asdict(scan_matcher.map.cfg)}
        directory = Path(store.path) / "keyframes" / f"windows_{weights}_{int(px)}px"
        index = directory / "index.json"
        try:
            meta = json.loads(index.read_text())
            if {k: meta.get(k) for k in record} == record:
                return cls(scan_matcher, np.array(meta["anchors"], dtype=np.float64), px, window_px, directory)
        except (OSError, ValueError, KeyError, TypeError):
            pass  # absent, unreadable or made otherwise: chosen again below
        _, poses, _ = store.keyframes()
        anchors = cls.choose_anchors(poses, reach_m, float(cfg.reanchor_yaw_deg))
        try:
            if directory.exists():
                shutil.rmtree(directory)  # windows of another map version or other settings
            directory.mkdir(parents=True)
            with atomic_path(index) as tmp:
                tmp.write_text(json.dumps({**record, "anchors": anchors.tolist()}, indent=1))
        except OSError:
            return cls(scan_matcher, anchors, px, window_px, None)  # read-only map: in memory
        return cls(scan_matcher, anchors, px, window_px, directory)


class VerificationWindows:
    """The windows one verification matches in (module docstring): `precomputed` (or None), then
    the windows embedded for its earlier places, kept while it runs (~2 MB each at 320 px)."""

    def __init__(self, matcher, precomputed: WindowEmbeddings | None) -> None:
        self.matcher = matcher  # the `Matcher` whose reach rule says which windows serve a pose
        self.precomputed = precomputed
        self.recent: list[tuple[MapSide, Pose2]] = []

    def lookup(self, radar_pose: Pose2) -> tuple[MapSide, Pose2] | None:
        hit = self.precomputed.lookup(radar_pose) if self.precomputed is not None else None
        if hit is not None:
            return hit
        for side, anchor in self.recent:
            if self.matcher.within_reach(anchor, side.size, radar_pose):
                return side, anchor
        return None

    def remember(self, side: MapSide, anchor: Pose2) -> None:
        """A window just embedded at `anchor` for a place of this verification."""
        self.recent.append((side, anchor))
