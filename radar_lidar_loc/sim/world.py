"""Procedural, seeded 2.5D worlds: a road graph and rasters of the static scene.

Frames: the world is the `map` frame (REP-103, x east, y north), spanning [0, size_m]^2. Raster
cell (row i, column j) covers x in [j, j+1) * res, y in [i, i+1) * res.

Each object cell stores one vertical interval above the local ground, `[z_lo, z_hi]` (units of
`HEIGHT_UNIT_M`; `z_hi == 0` means empty), and a material: a canopy has `z_lo` > 0 so lidar
and radar beams pass under it. Ground height and ground material live on a coarser 1 m grid.
Cars are not in the rasters: they are boxes per drive day (`sim.cars`).

One module, over 400 lines: the road graph, the world and its seeded builder; the builder's stages
share the rasters they paint.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.sim import materials as M
from radar_lidar_loc.sim.presets import WorldPreset, load_preset

HEIGHT_UNIT_M = 0.1  # z_lo / z_hi are uint8 in decimetres (max 25.5 m)
GROUND_RES_M = 1.0
_SHIFT = 2  # cv2 sub-pixel bits used when drawing
_MARGIN_M = 60.0  # roads stay this far from the world's edge


def _range(bounds: list[float]) -> tuple[float, float]:
    """A preset's `[low, high]` range (e.g. `RoadConfig.spacing_m`) as the pair it holds."""
    low, high = bounds
    return low, high


@dataclass
class RoadGraph:
    """Streets: intersections (N, 2) in metres, edges (E, 2) node indices, one polyline per edge."""

    nodes: np.ndarray
    edges: np.ndarray
    widths_m: np.ndarray  # (E,) kerb to kerb
    polylines: list[np.ndarray]  # each (P, 2), from edges[e, 0] to edges[e, 1], points ~2 m apart

    @property
    def lengths_m(self) -> np.ndarray:
        return np.array([np.linalg.norm(np.diff(p, axis=0), axis=1).sum() for p in self.polylines])

    def neighbours(self, node: int) -> list[tuple[int, int]]:
        """[(edge index, other node)] of the edges at `node`."""
        out = []
        for e, (a, b) in enumerate(self.edges):
            if a == node:
                out.append((e, int(b)))
            elif b == node:
                out.append((e, int(a)))
        return out


@dataclass
class World:
    """Static scene of one preset and seed; see the module docstring for frames and encodings."""

    preset: WorldPreset
    seed: int
    resolution_m: float
    z_lo: np.ndarray  # (H, W) uint8, decimetres above ground
    z_hi: np.ndarray  # (H, W) uint8, decimetres above ground, 0 = empty
    material: np.ndarray  # (H, W) uint8, sim.materials object ids
    ground_z: np.ndarray  # (Hg, Wg) float32 metres, 1 m cells
    ground_material: np.ndarray  # (Hg, Wg) uint8, sim.materials ground ids
    roads: RoadGraph
    parking_slots: np.ndarray  # (K, 3) x, y, yaw of kerb-side parking positions

    @property
    def size_m(self) -> float:
        return self.z_hi.shape[1] * self.resolution_m

    @staticmethod
    def generate(preset: str | WorldPreset, seed: int) -> World:
        """Build the world of `preset` (name, YAML path or WorldPreset) for integer `seed`."""
        p = load_preset(preset)
        if not isinstance(seed, (int, np.integer)) or seed < 0:
            raise BadInputError(f"world seed must be a non-negative integer, got {seed!r}")
        return _Builder(p, int(seed)).build()

    def ground_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Ground height (m) at map-frame points (nearest 1 m cell; outside the world: 0)."""
        gi = np.floor(np.asarray(y) / GROUND_RES_M).astype(np.int64)
        gj = np.floor(np.asarray(x) / GROUND_RES_M).astype(np.int64)
        h, w = self.ground_z.shape
        inside = (gi >= 0) & (gi < h) & (gj >= 0) & (gj < w)
        out = np.zeros(np.shape(gi), dtype=np.float32)
        out[inside] = self.ground_z[gi[inside], gj[inside]]
        return out

    def occupied_mask(self, z_min_m: float, z_max_m: float) -> np.ndarray:
        """(H, W) bool: cells whose object interval overlaps [z_min_m, z_max_m] above ground."""
        lo = int(np.floor(z_min_m / HEIGHT_UNIT_M))
        hi = int(np.ceil(z_max_m / HEIGHT_UNIT_M))
        return (self.z_hi > 0) & (self.z_hi.astype(np.int16) >= lo) & (self.z_lo.astype(np.int16) <= hi)


def world_rng(seed: int, name: str, purpose: str) -> np.random.Generator:
    """An independent generator per (seed, preset, purpose): adding one purpose never shifts another."""
    return np.random.default_rng([int(seed), zlib.crc32(name.encode()), zlib.crc32(purpose.encode())])


class _Builder:
    """Draws one world. Steps share the rasters; each step has its own random stream."""

    def __init__(self, preset: WorldPreset, seed: int) -> None:
        self.p = preset
        self.seed = seed
        self.res = preset.resolution_m
        self.n = int(round(preset.size_m / self.res))
        self.ng = int(round(preset.size_m / GROUND_RES_M))
        self.z_lo = np.zeros((self.n, self.n), np.uint8)
        self.z_hi = np.zeros((self.n, self.n), np.uint8)
        self.mat = np.zeros((self.n, self.n), np.uint8)
        self.ground_z = np.zeros((self.ng, self.ng), np.float32)
        self.river_mask_g = np.zeros((self.ng, self.ng), bool)

    def rng(self, purpose: str) -> np.random.Generator:
        return world_rng(self.seed, self.p.name, purpose)

    # ------------------------------------------------------------------ helpers
    def _px(self, pts_m: npt.ArrayLike) -> np.ndarray:
        """Metres -> cv2 fixed-point pixel coordinates (x = column, y = row)."""
        return np.round(np.asarray(pts_m) / self.res * (1 << _SHIFT)).astype(np.int32)

    def _draw_poly(self, raster: np.ndarray, corners_m: np.ndarray, value: int) -> None:
        cv2.fillConvexPoly(raster, self._px(corners_m), int(value), lineType=cv2.LINE_8, shift=_SHIFT)

    @staticmethod
    def _rect(cx: float, cy: float, length: float, width: float, yaw: float) -> np.ndarray:
        c, s = np.cos(yaw), np.sin(yaw)
        dx = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], float) * [length / 2, width / 2]
        return np.stack([cx + c * dx[:, 0] - s * dx[:, 1], cy + s * dx[:, 0] + c * dx[:, 1]], axis=1)

    def _put(self, mask: np.ndarray, lo_m: float | np.ndarray, hi_m: float | np.ndarray, mat: int,
             only_empty: bool = False) -> None:
        """Write an object interval and material into the cells of `mask`."""
        if only_empty:
            mask = mask & (self.z_hi == 0)
        lo = np.clip(np.round(np.asarray(lo_m) / HEIGHT_UNIT_M), 0, 254).astype(np.uint8)
        hi = np.clip(np.round(np.asarray(hi_m) / HEIGHT_UNIT_M), 1, 255).astype(np.uint8)
        self.z_lo[mask] = lo if lo.ndim == 0 else lo[mask]
        self.z_hi[mask] = hi if hi.ndim == 0 else hi[mask]
        self.mat[mask] = mat

    # ------------------------------------------------------------------ steps
    def build(self) -> World:
        self._river()
        roads = self._roads()
        road_mask = np.zeros((self.n, self.n), np.uint8)
        for poly, w in zip(roads.polylines, roads.widths_m):
            cv2.polylines(road_mask, [self._px(poly)], False, 255, thickness=max(1, int(round(w / self.res))),
                          lineType=cv2.LINE_8, shift=_SHIFT)
        for i in range(len(roads.nodes)):
            ws = [roads.widths_m[e] for e, _ in roads.neighbours(i)]
            if ws:
                cv2.circle(road_mask, tuple(int(v) for v in self._px(roads.nodes[i])), int(max(ws) / 2 / self.res
                           * (1 << _SHIFT)), 255, -1, lineType=cv2.LINE_8, shift=_SHIFT)
        dist = cv2.distanceTransform((road_mask == 0).astype(np.uint8), cv2.DIST_L2, 3) * self.res
        self._buildings(dist)
        self._kerbs(dist)
        self._walls_and_fences(roads, dist)
        self._vegetation(roads, dist)
        self._poles(roads)
        slots = self._parking(roads)
        ground_mat = self._ground_material(road_mask)
        return World(self.p, self.seed, self.res, self.z_lo, self.z_hi, self.mat, self.ground_z, ground_mat,
                     roads, slots)

    def _river(self) -> None:
        rc = self.p.river
        if not rc.enabled:
            self.river_centre = None
            return
        r = self.rng("river")
        size = self.p.size_m
        xs = (np.arange(self.ng) + 0.5) * GROUND_RES_M
        phase = r.uniform(0, 2 * np.pi)
        self.river_centre = size * r.uniform(0.4, 0.6), phase
        yc = self.river_centre[0] + 25.0 * np.sin(2 * np.pi * xs / 700.0 + phase)
        ys = (np.arange(self.ng) + 0.5) * GROUND_RES_M
        d = np.abs(ys[:, None] - yc[None, :])  # (rows=y, cols=x)
        half = rc.width_m / 2
        water = d < half
        bank = (d >= half) & (d < half + rc.embankment_width_m)
        t = (d - half) / max(rc.embankment_width_m, 1e-6)
        self.ground_z[water] = -2.0
        # Embankment: rises from the water to a crest, then falls back to the land level.
        prof = np.where(t < 0.5, -2.0 + (rc.embankment_height_m + 2.0) * (t / 0.5),
                        rc.embankment_height_m * (1 - (t - 0.5) / 0.5))
        self.ground_z[bank] = prof[bank]
        self.river_mask_g = water

    def _river_dist(self, pts: np.ndarray) -> np.ndarray:
        """Distance (m) of points from the river's centre line (inf without a river)."""
        if self.river_centre is None:
            return np.full(len(pts), np.inf)
        yc = self.river_centre[0] + 25.0 * np.sin(2 * np.pi * pts[:, 0] / 700.0 + self.river_centre[1])
        return np.abs(pts[:, 1] - yc)

    def _roads(self) -> RoadGraph:
        rc = self.p.roads
        r = self.rng("roads")
        size = self.p.size_m

        def axis() -> np.ndarray:
            v = [_MARGIN_M]
            while True:
                nxt = v[-1] + r.uniform(*_range(rc.spacing_m))
                if nxt > size - _MARGIN_M:
                    break
                v.append(nxt)
            return np.array(v)

        xs, ys = axis(), axis()
        nx, ny = len(xs), len(ys)
        gx, gy = np.meshgrid(xs, ys)
        nodes = np.stack([gx.ravel(), gy.ravel()], 1) + r.uniform(-rc.jitter_m, rc.jitter_m, (nx * ny, 2))
        nodes = np.clip(nodes, _MARGIN_M * 0.5, size - _MARGIN_M * 0.5)
        idx = np.arange(nx * ny).reshape(ny, nx)
        pairs = [(idx[j, i], idx[j, i + 1]) for j in range(ny) for i in range(nx - 1)]
        pairs += [(idx[j, i], idx[j + 1, i]) for j in range(ny - 1) for i in range(nx)]
        cand = np.array(pairs)
        rd = self.p.river
        keep = np.ones(len(cand), bool)
        if self.river_centre is not None:
            # Streets crossing the river: keep two as bridges. Nodes inside the river band are removed.
            mid = (nodes[cand[:, 0]] + nodes[cand[:, 1]]) / 2
            ya, yb = nodes[cand[:, 0], 1], nodes[cand[:, 1], 1]
            yc = self.river_centre[0] + 25.0 * np.sin(2 * np.pi * mid[:, 0] / 700.0 + self.river_centre[1])
            crosses = (np.minimum(ya, yb) < yc) & (np.maximum(ya, yb) > yc)
            cross_idx = np.flatnonzero(crosses)
            bridges = set(r.choice(cross_idx, size=min(2, len(cross_idx)), replace=False).tolist())
            keep &= ~crosses | np.isin(np.arange(len(cand)), list(bridges))
            band = rd.width_m / 2 + rd.embankment_width_m + 12.0
            bad_nodes = self._river_dist(nodes) < band
            keep &= ~(bad_nodes[cand[:, 0]] | bad_nodes[cand[:, 1]])
        # Drop streets at random while the graph stays connected.
        order = r.permutation(len(cand))
        n_drop = int(rc.drop_edge_prob * keep.sum())
        dropped = 0
        for e in order:
            if dropped >= n_drop:
                break
            if not keep[e]:
                continue
            keep[e] = False
            if self._components(len(nodes), cand[keep]) > self._components(len(nodes), cand[keep | (np.arange(len(cand)) == e)]):
                keep[e] = True
            else:
                dropped += 1
        edges = cand[keep]
        # Keep the largest connected component only.
        n_comp, labels = self._labels(len(nodes), edges)
        big = np.argmax(np.bincount(labels[edges[:, 0]], minlength=n_comp)) if len(edges) else 0
        edges = edges[labels[edges[:, 0]] == big]
        used = np.unique(edges)
        remap = -np.ones(len(nodes), int)
        remap[used] = np.arange(len(used))
        nodes, edges = nodes[used], remap[edges]
        widths = r.uniform(*_range(rc.width_m), len(edges))
        polylines = []
        for a, b in edges:
            pa, pb = nodes[a], nodes[b]
            length = np.linalg.norm(pb - pa)
            t = np.linspace(0, 1, max(2, int(length / 2.0) + 1))
            normal = np.array([-(pb - pa)[1], (pb - pa)[0]]) / max(length, 1e-9)
            bulge = r.uniform(-rc.bend_m, rc.bend_m) * np.sin(np.pi * t)
            polylines.append(pa[None] + t[:, None] * (pb - pa)[None] + bulge[:, None] * normal[None])
        return RoadGraph(nodes, edges, widths, polylines)

    @staticmethod
    def _labels(n: int, edges: np.ndarray) -> tuple[int, np.ndarray]:
        if len(edges) == 0:
            return n, np.arange(n)
        g = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
        return connected_components(g, directed=False)

    def _components(self, n: int, edges: np.ndarray) -> int:
        # Count only components that contain an edge (isolated nodes do not matter).
        n_comp, labels = self._labels(n, edges)
        return len(np.unique(labels[edges.ravel()])) if len(edges) else 0

    def _smooth_field(self, r: np.random.Generator, lo: float, hi: float, cells: int = 24) -> np.ndarray:
        """A smooth random field over the world in [lo, hi] (full resolution, float32)."""
        f = r.uniform(lo, hi, (cells, cells)).astype(np.float32)
        return cv2.resize(f, (self.n, self.n), interpolation=cv2.INTER_LINEAR)

    def _buildings(self, dist: np.ndarray) -> None:
        bc = self.p.buildings
        r = self.rng("buildings")
        area_km2 = (self.p.size_m / 1000.0) ** 2
        count = int(bc.per_km2 * area_km2)
        size = self.p.size_m
        cx, cy = r.uniform(0, size, count), r.uniform(0, size, count)
        length, width = r.uniform(*_range(bc.size_m), count), r.uniform(*_range(bc.size_m), count)
        yaw = r.integers(0, 2, count) * (np.pi / 2) + r.normal(0, 0.04, count)
        height = r.uniform(*_range(bc.height_m), count)
        label = np.zeros((self.n, self.n), np.uint8)
        # Taller buildings drawn last win where footprints overlap.
        for k in np.argsort(height):
            self._draw_poly(label, self._rect(cx[k], cy[k], length[k], width[k], yaw[k]),
                            int(np.clip(height[k] / HEIGHT_UNIT_M, 1, 255)))
        setback = self._smooth_field(r, *_range(bc.setback_m))
        label[dist < setback + self.res] = 0
        if self.river_centre is not None:
            river_near = cv2.resize((self.ground_z != 0).astype(np.uint8), (self.n, self.n),
                                    interpolation=cv2.INTER_NEAREST).astype(bool)
            label[river_near] = 0
        mask = label > 0
        self.z_hi[mask] = label[mask]
        self.z_lo[mask] = 0
        self.mat[mask] = M.BUILDING

    def _kerbs(self, dist: np.ndarray) -> None:
        kerb = (dist > 0) & (dist <= self.res * 1.01)
        self._put(kerb, 0.0, 0.12, M.KERB, only_empty=True)

    def _along_road(self, r: np.random.Generator, roads: RoadGraph, count: int) -> tuple[np.ndarray, ...]:
        """Random points on streets: (position (count, 2), unit direction (count, 2), edge index (count,))."""
        lengths = roads.lengths_m
        e = r.choice(len(lengths), size=count, p=lengths / lengths.sum())
        pos, dirs = np.zeros((count, 2)), np.zeros((count, 2))
        for k in range(count):
            poly = roads.polylines[e[k]]
            i = r.integers(0, len(poly) - 1)
            t = r.uniform()
            pos[k] = poly[i] + t * (poly[i + 1] - poly[i])
            d = poly[i + 1] - poly[i]
            dirs[k] = d / max(np.linalg.norm(d), 1e-9)
        return pos, dirs, e

    def _walls_and_fences(self, roads: RoadGraph, dist: np.ndarray) -> None:
        fc = self.p.fences
        r = self.rng("fences")
        count = int(fc.per_km2 * (self.p.size_m / 1000.0) ** 2)
        if count == 0:
            return
        pos, dirs, e = self._along_road(r, roads, count)
        normal = np.stack([-dirs[:, 1], dirs[:, 0]], 1) * r.choice([-1.0, 1.0], (count, 1))
        offset = roads.widths_m[e] / 2 + r.uniform(2.0, 10.0, count)
        length = r.uniform(*_range(fc.length_m), count)
        height = r.uniform(*_range(fc.height_m), count)
        is_wall = r.uniform(size=count) < self.p.buildings.wall_prob
        for k in range(count):
            c = pos[k] + normal[k] * offset[k]
            t = np.linspace(-0.5, 0.5, max(2, int(length[k] / (self.res / 2))))
            pts = c[None] + t[:, None] * dirs[k][None] * length[k]
            ij = np.unique(np.floor(pts / self.res).astype(np.int64), axis=0)
            ij = ij[(ij >= 0).all(1) & (ij < self.n).all(1)]
            free = (self.z_hi[ij[:, 1], ij[:, 0]] == 0) & (dist[ij[:, 1], ij[:, 0]] > 1.0)
            ii, jj = ij[free, 1], ij[free, 0]
            self.z_lo[ii, jj] = 0
            self.z_hi[ii, jj] = int(round((height[k] + (0.6 if is_wall[k] else 0.0)) / HEIGHT_UNIT_M))
            self.mat[ii, jj] = M.WALL if is_wall[k] else M.FENCE

    def _vegetation(self, roads: RoadGraph, dist: np.ndarray) -> None:
        vc = self.p.vegetation
        r = self.rng("vegetation")
        size = self.p.size_m
        tree_list: list[tuple[float, float, float, float]] = []  # (x, y, canopy radius, canopy top)
        for poly, w in zip(roads.polylines, roads.widths_m):
            seg = np.diff(poly, axis=0)
            seg_len = np.linalg.norm(seg, axis=1)
            s_cum = np.concatenate([[0], np.cumsum(seg_len)])
            for side in (-1.0, 1.0):
                for s in np.arange(r.uniform(0, vc.street_tree_spacing_m), s_cum[-1], vc.street_tree_spacing_m):
                    if r.uniform() > vc.street_tree_prob:
                        continue
                    i = min(np.searchsorted(s_cum, s, side="right") - 1, len(seg) - 1)
                    d = seg[i] / max(seg_len[i], 1e-9)
                    p0 = poly[i] + d * (s - s_cum[i]) + side * np.array([-d[1], d[0]]) * (w / 2 + 1.5)
                    tree_list.append((p0[0], p0[1], r.uniform(*_range(vc.canopy_radius_m)),
                                      r.uniform(*_range(vc.canopy_top_m))))
        n_park = int(vc.park_trees_per_km2 * (size / 1000.0) ** 2)
        px, py = r.uniform(0, size, n_park), r.uniform(0, size, n_park)
        for x, y in zip(px, py):
            tree_list.append((x, y, r.uniform(*_range(vc.canopy_radius_m)), r.uniform(*_range(vc.canopy_top_m))))
        trees = np.array(tree_list) if tree_list else np.zeros((0, 4))
        ij = np.clip((trees[:, :2] / self.res).astype(int), 0, self.n - 1)
        ok = (dist[ij[:, 1], ij[:, 0]] > 1.0) & (self.z_hi[ij[:, 1], ij[:, 0]] == 0)
        ok &= self._river_dist(trees[:, :2]) > self.p.river.width_m / 2 + 1.0
        trees = trees[ok]
        can_hi = np.zeros((self.n, self.n), np.uint8)
        for x, y, rad, top in trees[np.argsort(trees[:, 3])]:
            cv2.circle(can_hi, tuple(int(v) for v in self._px([x, y])), int(rad / self.res * (1 << _SHIFT)),
                       int(top / HEIGHT_UNIT_M), -1, lineType=cv2.LINE_8, shift=_SHIFT)
        canopy = can_hi > 0
        base = self._smooth_field(r, 2.2, 3.5)
        self._put(canopy, base, can_hi.astype(np.float32) * HEIGHT_UNIT_M, M.FOLIAGE, only_empty=True)
        # Bushes and hedges: low foliage from the ground up.
        n_b = int(vc.bushes_per_km2 * (size / 1000.0) ** 2)
        bush = np.zeros((self.n, self.n), np.uint8)
        bx, by = r.uniform(0, size, n_b), r.uniform(0, size, n_b)
        for x, y in zip(bx, by):
            cv2.circle(bush, tuple(int(v) for v in self._px([x, y])), int(r.uniform(0.8, 2.5) / self.res
                       * (1 << _SHIFT)), int(r.uniform(0.8, 2.2) / HEIGHT_UNIT_M), -1, lineType=cv2.LINE_8,
                       shift=_SHIFT)
        bm = (bush > 0) & (dist > 0.8)
        self._put(bm, 0.0, bush.astype(np.float32) * HEIGHT_UNIT_M, M.FOLIAGE, only_empty=True)
        # Trunks last: they stand under the canopy.
        ij = np.clip((trees[:, :2] / self.res).astype(int), 0, self.n - 1)
        self.z_lo[ij[:, 1], ij[:, 0]] = 0
        self.z_hi[ij[:, 1], ij[:, 0]] = np.clip(np.round(trees[:, 3] * 0.8 / HEIGHT_UNIT_M), 1, 255).astype(np.uint8)
        self.mat[ij[:, 1], ij[:, 0]] = M.TRUNK

    def _poles(self, roads: RoadGraph) -> None:
        fc = self.p.furniture
        r = self.rng("poles")
        for poly, w in zip(roads.polylines, roads.widths_m):
            seg = np.diff(poly, axis=0)
            seg_len = np.linalg.norm(seg, axis=1)
            s_cum = np.concatenate([[0], np.cumsum(seg_len)])
            for side in (-1.0, 1.0):
                for s in np.arange(r.uniform(0, fc.pole_spacing_m), s_cum[-1], fc.pole_spacing_m):
                    i = min(np.searchsorted(s_cum, s, side="right") - 1, len(seg) - 1)
                    d = seg[i] / max(seg_len[i], 1e-9)
                    p0 = poly[i] + d * (s - s_cum[i]) + side * np.array([-d[1], d[0]]) * (w / 2 + 0.7)
                    ii, jj = int(p0[1] / self.res), int(p0[0] / self.res)
                    if not (0 <= ii < self.n and 0 <= jj < self.n) or self.z_hi[ii, jj] > 0 and \
                            self.mat[ii, jj] != M.FOLIAGE:
                        continue
                    sign = r.uniform() < fc.sign_prob
                    self.z_lo[ii, jj] = 0
                    self.z_hi[ii, jj] = int((r.uniform(2.2, 3.0) if sign else r.uniform(6.0, 9.0)) / HEIGHT_UNIT_M)
                    self.mat[ii, jj] = M.SIGN if sign else M.POLE

    def _parking(self, roads: RoadGraph) -> np.ndarray:
        pc = self.p.parking
        r = self.rng("parking")
        slots = []
        for poly, w in zip(roads.polylines, roads.widths_m):
            seg = np.diff(poly, axis=0)
            seg_len = np.linalg.norm(seg, axis=1)
            s_cum = np.concatenate([[0], np.cumsum(seg_len)])
            for side in (-1.0, 1.0):
                # No parking within 15 m of an intersection.
                for s in np.arange(15.0, s_cum[-1] - 15.0, pc.spacing_m):
                    if r.uniform() > pc.slot_prob:
                        continue
                    i = min(np.searchsorted(s_cum, s, side="right") - 1, len(seg) - 1)
                    d = seg[i] / max(seg_len[i], 1e-9)
                    p0 = poly[i] + d * (s - s_cum[i]) + side * np.array([-d[1], d[0]]) * (w / 2 - 1.1)
                    slots.append((p0[0], p0[1], np.arctan2(d[1], d[0])))
        return np.array(slots, dtype=np.float64).reshape(-1, 3)

    def _ground_material(self, road_mask: np.ndarray) -> np.ndarray:
        off_road = M.PAVEMENT if self.p.name == "urban" else M.GRASS
        g = np.full((self.ng, self.ng), off_road, np.uint8)
        road_g = cv2.resize(road_mask, (self.ng, self.ng), interpolation=cv2.INTER_AREA) > 127
        g[road_g] = M.ASPHALT
        g[self.river_mask_g & ~road_g] = M.WATER
        # Bridges: roads over the river stay at land level.
        self.ground_z[road_g & (self.ground_z < 0)] = 0.0
        return g
