"""Shared-embedding scan-to-map matcher: candidate SE(2) offsets scored by Euclidean distance.

Frames and images. A radar BEV (`PolarScan.to_cartesian`) and a map window (`MapStore.window`) are
W x W float32 images in the BEV convention of docs/internal-api.md: row 0 = forward (+x), column
0 = left (+y); pixel (r, c) is the point x = (c0 - r) * res, y = (c0 - c) * res, c0 = (W - 1) / 2.

Candidates. The true radar pose T is the predicted pose P composed with an offset
delta = (t, theta): T = P @ delta, t in metres in P's frame, theta in radians. The map window is
embedded once, in the frame of an *anchor* pose A (the pose it was fetched at); G = A^-1 P
= (g, phi) places the prediction in that window. A radar point q (frame T) lies at the anchor-frame
point R(phi + theta) q + g + s with s = R(phi) t. For each theta the radar embedding is warped once
(rotation phi + theta, the sub-pixel part of g) and the score over all integer-pixel shifts s is
the squared Euclidean distance

    D(s, theta) = sum_v w(v) ||e_r(v) - e_m(v + s)||^2
                = sum w ||e_r||^2 + (w * ||e_m||^2)(s) - 2 sum_c (w e_r,c * e_m,c)(s)

over the radar's disc w, the two correlations computed by FFT (the map-side spectra once per
scan crop, the map embedding once per window). Distances (mean per disc pixel) become a softmax
over all candidates; its moments give the offset mean and its full 3x3 covariance.

This module is the inference path: numpy and OpenCV, no torch (the nodes do not import it;
docs/performance.md, "Memory"). Training scores the same candidates differentiably in torch
(`training.candidate_scoring`, which also gives the per-axis marginals its loss scores);
test/test_matcher.py holds the two to the same distances.
"""

from __future__ import annotations

import functools
import itertools
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2


@dataclass
class MatcherConfig:
    """Search grid and image sizes of the matcher.

    resolution_m: metres per pixel of the radar BEV and the map window (both).
    radar_px: radar BEV width (pixels). fft_px: correlation canvas width (pixels).
    disc_radius_px: radius of the radar disc that is scored (pixels; beyond it radar is ignored).
    search_px: translation half-range in pixels per axis (12 px x 0.5 m = +-6 m).
    rotation_step_deg, rotation_steps: rotation candidates theta = k * step, |k| <= steps.
    anchor_px: width of the map window embedded once and reused while the vehicle stays in it.
    reanchor_distance_m, reanchor_yaw_deg: fetch and embed a new window beyond these.
    peak_offset: report the best candidate refined between grid points (a parabola through the
      per-rotation minimum distances, then through the distances around the best shift of that
      rotation) instead of the softmax mean; the covariance becomes the softmax's second moment
      about that offset. Inference only (training scores the softmax). It tracks closer than the
      mean, whose pull towards the search centre biases every match (docs/results.md).
    """

    resolution_m: float = 0.5
    radar_px: int = 256
    fft_px: int = 256
    disc_radius_px: int = 112
    search_px: int = 12
    rotation_step_deg: float = 1.5
    rotation_steps: int = 4
    anchor_px: int = 384
    reanchor_distance_m: float = 16.0
    reanchor_yaw_deg: float = 20.0
    peak_offset: bool = True

    def __post_init__(self) -> None:
        if self.resolution_m <= 0:
            raise BadInputError(f"parameter 'resolution_m' must be > 0, got {self.resolution_m}")
        if self.search_px < 1 or self.rotation_steps < 0 or self.rotation_step_deg <= 0:
            raise BadInputError("parameters 'search_px' >= 1, 'rotation_steps' >= 0, 'rotation_step_deg' > 0 needed")
        if self.disc_radius_px + self.search_px + 2 > self.fft_px // 2:
            raise BadInputError(
                f"disc_radius_px ({self.disc_radius_px}) + search_px ({self.search_px}) + 2 must fit in half of "
                f"fft_px ({self.fft_px}) so the FFT correlation does not wrap around"
            )
        if self.disc_radius_px * 2 > self.radar_px:
            raise BadInputError(f"disc_radius_px {self.disc_radius_px} exceeds half of radar_px {self.radar_px}")
        margin_m = (self.anchor_px - self.fft_px) / 2 * self.resolution_m
        if self.anchor_px < self.fft_px or self.reanchor_distance_m >= margin_m:
            raise BadInputError(
                f"anchor_px ({self.anchor_px}) must exceed fft_px ({self.fft_px}) by more than "
                f"2 * reanchor_distance_m / resolution_m ({self.reanchor_distance_m} m)"
            )

    @property
    def thetas_rad(self) -> np.ndarray:
        k = np.arange(-self.rotation_steps, self.rotation_steps + 1)
        return np.deg2rad(k * self.rotation_step_deg)

    @property
    def search_m(self) -> float:
        return self.search_px * self.resolution_m

    @property
    def search_deg(self) -> float:
        return self.rotation_steps * self.rotation_step_deg

    def near_search_edge(self, offset: np.ndarray) -> bool:
        """True when an offset (tx m, ty m, theta rad) lies in the outer tenth of the search range."""
        return (max(abs(offset[0]), abs(offset[1])) > 0.9 * self.search_m
                or abs(math.degrees(offset[2])) > 0.9 * self.search_deg)


def canvas_coords(n: int, res: float) -> tuple[np.ndarray, np.ndarray]:
    """Metric coordinates (x, y) in metres of every pixel of an n x n BEV canvas, each (n, n)."""
    c = ((n - 1) / 2.0 - np.arange(n, dtype=np.float64)) * res
    return np.broadcast_to(c[:, None], (n, n)), np.broadcast_to(c[None, :], (n, n))


def _warped(hwc: np.ndarray, angles: np.ndarray, g_frac: np.ndarray, cfg: MatcherConfig) -> Iterator[np.ndarray]:
    """A channels-last radar embedding hwc ((H, W) or (H, W, C), C <= 4) placed into the N x N
    correlation canvas, one image per angle (rad), same layout: out(v) = e(R(angle)^-1 (v - g_frac))
    in the BEV convention (g_frac (2,) m), bilinear, zeros outside (OpenCV's inverse affine map
    from canvas pixel (column, row) to source pixel)."""
    h, w = hwc.shape[:2]
    n, res = cfg.fft_px, cfg.resolution_m
    c0n, c0h, c0w = (n - 1) / 2.0, (h - 1) / 2.0, (w - 1) / 2.0
    gx, gy = float(g_frac[0]) / res, float(g_frac[1]) / res
    for a in angles:
        ca, sa = math.cos(a), math.sin(a)
        m = np.array([[ca, -sa, c0w + sa * (c0n - gx) - ca * (c0n - gy)],
                      [sa, ca, c0h - ca * (c0n - gx) - sa * (c0n - gy)]])
        out = cv2.warpAffine(hwc, m, (n, n), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        yield out.reshape((n, n) + hwc.shape[2:])


@functools.lru_cache(maxsize=4)
def _radar_disc(h: int, w: int, radius_px: int) -> np.ndarray:
    """(H, W) float32 disc of `radius_px` around the image centre (the scored radar area)."""
    r, c = np.meshgrid(np.arange(h) - (h - 1) / 2.0, np.arange(w) - (w - 1) / 2.0, indexing="ij")
    return ((r * r + c * c) <= radius_px ** 2).astype(np.float32)


def disc_mask(g_frac: np.ndarray, cfg: MatcherConfig) -> np.ndarray:
    """(N, N) float32 mask of the scored radar disc centred at g_frac (2,) metres in the canvas."""
    vx, vy = canvas_coords(cfg.fft_px, cfg.resolution_m)
    d2 = (vx - float(g_frac[0])) ** 2 + (vy - float(g_frac[1])) ** 2
    return (d2 <= (cfg.disc_radius_px * cfg.resolution_m) ** 2).astype(np.float32)


def channels_last(e: np.ndarray) -> np.ndarray:
    """(C, H, W) float32 -> (H, W, C) contiguous float32 (OpenCV's layout; (H, W) for C = 1)."""
    return np.ascontiguousarray(np.moveaxis(e, 0, -1) if e.shape[0] > 1 else e[0], dtype=np.float32)


def _planes(hwc: np.ndarray) -> list[np.ndarray]:
    """(N, N, C) or (N, N) float32 -> the planes the search transforms: complex64 (N, N) planes
    for the channel pairs (2p the real, 2p + 1 the imaginary part) and, for an odd C, the last
    channel as a real float32 plane."""
    if hwc.ndim == 2:
        return [np.ascontiguousarray(hwc)]
    c_ = hwc.shape[-1]
    pairs = np.ascontiguousarray(hwc[..., : c_ - c_ % 2]).view(np.complex64)
    out = list(np.ascontiguousarray(pairs.transpose(2, 0, 1)))
    if c_ % 2:
        out.append(np.ascontiguousarray(hwc[..., -1]))
    return out


def _dft(plane: np.ndarray) -> np.ndarray:
    """Full 2-D DFT (N, N) complex64 of a complex64 or a real float32 (N, N) plane (OpenCV: on one
    thread ~1.5 x faster than torch's and ~4 x faster than numpy's per plane here)."""
    if np.iscomplexobj(plane):
        plane = plane.view(np.float32).reshape(*plane.shape, 2)
        return cv2.dft(plane).view(np.complex64)[..., 0]
    return cv2.dft(plane, flags=cv2.DFT_COMPLEX_OUTPUT).view(np.complex64)[..., 0]


@dataclass
class RadarSide:
    """The radar half of the candidate distances for one placement (phi, g_frac) of a radar
    embedding: what every map crop it is compared with shares (verification compares one scan with
    up to 15 places at the same placement; `EmbeddedScan` keeps it).

    Channels travel in pairs: channel 2p is the real and 2p + 1 the imaginary part of one complex
    plane (an odd count's last channel is a real plane). For real x0, x1, m0, m1 the real part of the inverse
    DFT of conj(DFT(x0 + i x1) * conj(DFT(m0 + i m1))), read at shift s, is corr(x0, m0)(s) +
    corr(x1, m1)(s): the sum over channels the distance needs, with one complex DFT per pair where
    one real DFT per channel would cost about as much each.

    spectrum: (R, P, N, N) complex64 full DFTs of the rotated, shifted, disc-masked embedding's
    channel pairs; energy: (R,) float64 its sum of squares; mask_spectrum: (N, N) complex64 DFT of
    the disc mask; area: the disc's pixel count.
    """

    spectrum: np.ndarray
    energy: np.ndarray
    mask_spectrum: np.ndarray
    area: float


def masked_radar(e_radar: np.ndarray, cfg: MatcherConfig) -> np.ndarray:
    """(C, H, W) radar embedding -> its scored disc, channels last (`channels_last`). Masked in
    the radar frame first (the disc maps onto the canvas disc), so a warped image needs no second
    pass; it differs from training's grid_sample path only at the rim."""
    _, h, w = e_radar.shape
    return channels_last(e_radar * _radar_disc(h, w, cfg.disc_radius_px))


def rotated_spectra(hwc: np.ndarray, angles: np.ndarray, g_frac: np.ndarray, cfg: MatcherConfig,
                    spectrum: np.ndarray, energy: np.ndarray) -> None:
    """`masked_radar`'s output placed at each of the R angles (rad) and g_frac (2,) m, written into
    spectrum (R, P, N, N) complex64 (its channel pairs' DFTs) and energy (R,) (its sums of squares)."""
    for j, warped in enumerate(_warped(hwc, angles, g_frac, cfg)):
        flat = warped.reshape(-1)
        energy[j] = float(np.dot(flat, flat))
        for p, plane in enumerate(_planes(warped)):
            spectrum[j, p] = _dft(plane)


def radar_side(e_radar: np.ndarray, phi: float, g_frac: np.ndarray, cfg: MatcherConfig) -> RadarSide:
    """The radar half of the distances: e_radar (C, H, W) float32 (C <= 4) placed at (phi rad,
    g_frac (2,) m)."""
    angles = phi + cfg.thetas_rad
    spectrum = np.empty((len(angles), (e_radar.shape[0] + 1) // 2, cfg.fft_px, cfg.fft_px), np.complex64)
    energy = np.empty(len(angles))
    rotated_spectra(masked_radar(e_radar, cfg), angles, g_frac, cfg, spectrum, energy)
    mask = disc_mask(g_frac, cfg)
    return RadarSide(spectrum, energy, _dft(mask), max(float(mask.sum()), 1.0))


@dataclass
class MapSide:
    """A map embedding prepared for the search, once per window: hwc (W, W, C) float32 channels
    last (`channels_last`; (W, W) for one channel), sq (W, W) float32 the sum of squares over
    channels. `crop` gives the
    N x N part a match reads (views, no copies)."""

    hwc: np.ndarray
    sq: np.ndarray
    precomputed: bool = False  # embedded before the query, off the place (`tracking.window_embeddings`)

    @staticmethod
    def of(e_map: np.ndarray) -> MapSide:
        """From a (C, W, W) float32 embedding."""
        return MapSide(channels_last(e_map), np.einsum("cij,cij->ij", e_map, e_map))

    @staticmethod
    def of_channels_last(hwc: np.ndarray, precomputed: bool = False) -> MapSide:
        """From an embedding already channels last ((W, W, C) or (W, W) float32; a precomputed
        window, `tracking.window_embeddings`)."""
        sq = hwc * hwc if hwc.ndim == 2 else np.einsum("ijc,ijc->ij", hwc, hwc)
        return MapSide(hwc, sq, precomputed)

    @property
    def size(self) -> int:
        """The window's width (pixels)."""
        return self.sq.shape[-1]

    def crop(self, r0: int, c0: int, n: int) -> MapSide:
        return MapSide(self.hwc[r0:r0 + n, c0:c0 + n], self.sq[r0:r0 + n, c0:c0 + n], self.precomputed)


@functools.lru_cache(maxsize=4)
def shift_window_dft(n: int, search_px: int) -> tuple[np.ndarray, np.ndarray]:
    """The real part of the inverse 2-D DFT of the conjugate of an (n, n) spectrum Q, evaluated at
    the search's shifts only: Re(idft2(conj(Q)))[u, v] = Re(A @ Q @ B)[u, v] for u, v in
    -search_px..search_px (mod n). A (S, n) holds the DFT's rows at those shifts, B (n, S) its
    columns, both with 1 / n; complex64. Q is formed as radar spectrum x conjugate map spectrum.
    (Two products with all n columns cost less than folding Q to its n // 2 + 1 Hermitian columns
    first: 1.3 against 2.2 ms for 9 rotations, one thread, 2026-12-24.)"""
    shifts = np.arange(-search_px, search_px + 1, dtype=np.float64) % n
    k = np.arange(n, dtype=np.float64)
    a = np.exp(-2j * math.pi * shifts[:, None] * k[None, :] / n) / n
    return a.astype(np.complex64), np.ascontiguousarray(a.T.astype(np.complex64))


def map_distances(side: RadarSide, crop: MapSide, cfg: MatcherConfig) -> np.ndarray:
    """The map half: `side` compared with an N x N map crop (`MapSide.crop`) -> (R, S, S) mean
    squared distances, float64. Index [j, i, k] is theta_j and canvas shift (row i - K, column
    k - K), i.e. s = (-(i - K), -(k - K)) * res. The correlations are transformed back only at the
    S x S shifts searched (`shift_window_dft`)."""
    a, b = shift_window_dft(cfg.fft_px, cfg.search_px)
    # D = energy + corr(disc, sum_c e_m,c^2) - 2 sum_c corr(e_r,c, e_m,c): the disc term is the
    # same for every rotation (transformed back once), the cross term one spectrum per rotation.
    disc_term = (a @ (side.mask_spectrum * np.conj(_dft(np.ascontiguousarray(crop.sq)))) @ b).real
    q = np.empty(side.spectrum.shape[:1] + side.spectrum.shape[2:], np.complex64)
    term = np.empty_like(q)
    for p, plane in enumerate(_planes(crop.hwc)):
        np.multiply(side.spectrum[:, p], np.conj(_dft(plane)) * np.float32(-2.0), out=term if p else q)
        if p:
            q += term
    cross_term = (a @ q @ b).real
    return (side.energy[:, None, None] + disc_term[None].astype(np.float64) + cross_term) / side.area


def candidate_offsets(phi: float, cfg: MatcherConfig) -> np.ndarray:
    """(R, S, S, 3) offsets delta = (tx m, ty m, theta rad) in the predicted frame per candidate."""
    res, kk = cfg.resolution_m, cfg.search_px
    k = np.arange(-kk, kk + 1, dtype=np.float64)
    sx, sy = np.meshgrid(-k * res, -k * res, indexing="ij")
    c, s = math.cos(phi), math.sin(phi)
    r = len(cfg.thetas_rad)
    out = np.empty((r, len(k), len(k), 3))
    out[..., 0] = c * sx + s * sy  # t = R(-phi) s
    out[..., 1] = -s * sx + c * sy
    out[..., 2] = cfg.thetas_rad[:, None, None]
    return out


@dataclass
class Posterior:
    """Softmax over the candidates of one match. prob (R, S, S); offsets (R, S, S, 3) (m, m, rad);
    mean (3,) the expected offset; cov (3, 3) its covariance (m^2, m*rad, rad^2)."""

    prob: np.ndarray
    offsets: np.ndarray
    mean: np.ndarray
    cov: np.ndarray


def posterior(distances: np.ndarray, temperature: float, phi: float, cfg: MatcherConfig) -> Posterior:
    """Softmax of -distance / temperature over all candidates (R, S, S) and its moments."""
    logits = -np.asarray(distances, dtype=np.float64) / temperature
    prob = np.exp(logits - logits.max())
    prob /= prob.sum()
    offsets = candidate_offsets(phi, cfg)
    flat_p, flat_o = prob.reshape(-1), offsets.reshape(-1, 3)
    mean = flat_p @ flat_o
    centred = flat_o - mean
    cov = (centred * flat_p[:, None]).T @ centred
    return Posterior(prob, offsets, mean, cov)


def _parabola_vertex(v: np.ndarray, k: int) -> float:
    """Sub-sample position (in [-0.5, 0.5]) of the minimum of `v` around its sample k."""
    if k <= 0 or k >= len(v) - 1:
        return 0.0
    curv = v[k - 1] - 2.0 * v[k] + v[k + 1]
    return float(np.clip(0.5 * (v[k - 1] - v[k + 1]) / curv, -0.5, 0.5)) if curv > 0 else 0.0


def refined_peak(distances: np.ndarray, offsets: np.ndarray, cfg: MatcherConfig) -> np.ndarray:
    """The best candidate offset (tx m, ty m, theta rad) refined between grid points.

    distances (R, S, S) of one match; offsets (R, S, S, 3) its candidate offsets. Rotation: a
    parabola through the minimum distance of each rotation; translation: parabolas along the row
    and column through the best shift of the best rotation.
    """
    r = distances.shape[0]
    per_rot = distances.reshape(r, -1).min(axis=1)
    k = int(np.argmin(per_rot))
    plane = distances[k]
    i, j = (int(n) for n in np.unravel_index(int(np.argmin(plane)), plane.shape))
    out = offsets[k, i, j].copy()
    di, dj = _parabola_vertex(plane[:, j], i), _parabola_vertex(plane[i, :], j)
    if di:
        out[:2] += di * (offsets[k, i + 1, j, :2] - offsets[k, i - 1, j, :2]) / 2.0
    if dj:
        out[:2] += dj * (offsets[k, i, j + 1, :2] - offsets[k, i, j - 1, :2]) / 2.0
    out[2] = cfg.thetas_rad[k] + _parabola_vertex(per_rot, k) * math.radians(cfg.rotation_step_deg)
    return out


# ---------------------------------------------------------------------------------------- embedders
class LearnedEmbedder:
    """Embeds BEV images with the tracking net's ONNX twin (`nn.onnx_net.OnnxNet`, kind "tracking").

    temperature: the softmax temperature trained with the net (its twin's metadata).
    doppler_corrected: the net was trained on radar BEVs with the Doppler range shift undone
    (`tracking.bev`); a net trained without it learned its training speeds' average shift and
    must get uncorrected BEVs.
    """

    name = "shared_embedding"

    def __init__(self, net) -> None:
        from radar_lidar_loc.nn.specs import training_doppler_beta

        self.net = net
        self.temperature = float(net.info["temperature"])
        self.doppler_corrected = training_doppler_beta(net.meta) > 0

    def embed(self, image: np.ndarray, kind: str) -> np.ndarray:
        """(W, W) float32 image -> (C, W, W) float32 embedding; `kind` is 'radar' or 'map' (same net)."""
        return self.net.run(np.asarray(image, dtype=np.float32)[None, None])[0]


class RawEmbedder:
    """The handcrafted baseline: no learning, the images themselves compared by Euclidean distance.

    The radar BEV is scaled so its 99th percentile inside the disc is 1 and clipped (occupancy is
    0/1); the temperature follows the spread of each scan's distances (`temperature = None`).
    """

    name = "handcrafted"
    temperature = None
    doppler_corrected = True  # raw images: always compare the physically corrected BEV

    def __init__(self, spread_fraction: float = 0.08) -> None:
        self.spread_fraction = spread_fraction

    def embed(self, image: np.ndarray, kind: str) -> np.ndarray:
        img = np.asarray(image, dtype=np.float32)
        if kind == "radar":
            scale = float(np.percentile(img, 99)) or 1.0
            img = np.clip(img / scale, 0.0, 1.0)
        return np.ascontiguousarray(img)[None]


# ---------------------------------------------------------------------------------------- matcher
@dataclass
class MatchResult:
    """One scan matched against the map around a predicted radar pose.

    offset: delta (x m, y m, yaw rad) of the matched radar pose in the predicted radar frame.
    covariance: (3, 3) of the offset (m^2, m*rad, rad^2). pose: predicted @ offset (map frame).
    min_distance: smallest mean squared embedding distance; confidence: 1 - normalised entropy of
    the candidate distribution (0 = flat, 1 = one candidate); at_edge: the mean (or, with
    `peak_offset`, the reported peak) lies in the outer tenth of the search range (the true offset
    may be outside it); runtime_ms: wall time of match.
    """

    offset: np.ndarray
    covariance: np.ndarray
    pose: Pose2
    min_distance: float
    confidence: float
    at_edge: bool
    runtime_ms: float


class RotationGrid:
    """Spectra of one scan's radar embedding at rotation angles k * rotation_step_deg (g_frac = 0),
    filled on demand (`EmbeddedScan.grid_side`). One per `Matcher`, handed from scan to scan: the
    ~40 MB of spectra are allocated once, not paged in afresh for every verification; the scan
    that uses it last owns it (`owner`, a scan's serial number) and a new owner starts empty.

    first: angle index of entry 0; spectrum (A, P, N, N) complex64; energy (A,); done (A,) bool;
    mask: the DFT of the disc mask at g_frac = 0 and its area (the same for every scan).
    """

    def __init__(self) -> None:
        self.owner = -1
        self.first = 0
        self.spectrum: np.ndarray | None = None
        self.energy = np.empty(0)
        self.done = np.zeros(0, bool)
        self.mask: tuple[np.ndarray, float] | None = None

    def claim(self, owner: int) -> None:
        if self.owner != owner:
            self.owner = owner
            self.done[:] = False

    def cover(self, lo: int, hi: int, pairs: int, cfg: MatcherConfig) -> np.ndarray:
        """Make entries for angle indices lo..hi exist (computed ones kept) -> the spectrum array."""
        old = self.spectrum if self.spectrum is not None and self.spectrum.shape[1] == pairs else None
        if old is not None and self.first <= lo and hi < self.first + len(old):
            return old
        # Sized for every placement within the matcher's re-anchoring yaw (a match beyond it gets
        # a new window at its own yaw, k = 0), grown only for a larger request.
        reach = int(math.ceil(cfg.reanchor_yaw_deg / cfg.rotation_step_deg)) + cfg.rotation_steps
        first, last = min(lo, -reach), max(hi, reach)
        if old is not None:
            first, last = min(first, self.first), max(last, self.first + len(old) - 1)
        grown = np.empty((last - first + 1, pairs, cfg.fft_px, cfg.fft_px), np.complex64)
        energy, done = np.empty(len(grown)), np.zeros(len(grown), bool)
        if old is not None:
            at = self.first - first
            grown[at:at + len(old)], energy[at:at + len(old)] = old, self.energy
            done[at:at + len(old)] = self.done
        self.spectrum, self.energy, self.done, self.first = grown, energy, done, first
        return grown


_serials = itertools.count()


class EmbeddedScan:
    """A radar BEV (radar frame) embedded once, with its `RadarSide` per placement kept, so that one
    scan matched at several poses pays the network and the radar-side FFTs once per placement.

    embedding: (C, W, W) float32; `side(phi, g_frac)` the radar half for that placement
    (phi rad, g_frac (2,) m), cached for the last `keep` placements; `grid_side(k)` the radar half
    at phi = k rotation steps and no sub-pixel shift, from one spectrum per rotation angle
    (`RotationGrid`; `rotations`: the matcher's, None = a private one): matches whose placements
    are snapped to that grid (`Matcher.match`'s `snap`) share every rotation they have in common.
    """

    def __init__(self, embedding: np.ndarray, cfg: MatcherConfig, keep: int = 4,
                 rotations: RotationGrid | None = None) -> None:
        self.embedding = embedding
        self.cfg = cfg
        self.keep = keep
        self._sides: dict[tuple[float, float, float], RadarSide] = {}
        self._masked: np.ndarray | None = None
        self._rotations = rotations if rotations is not None else RotationGrid()
        self._serial = next(_serials)

    def grid_side(self, k: int) -> RadarSide:
        """The radar half at phi = k * rotation_step_deg, g_frac = 0 (`radar_side(embedding,
        k * step, 0)`, to float rounding of the angles)."""
        cfg = self.cfg
        lo, hi = k - cfg.rotation_steps, k + cfg.rotation_steps
        grid = self._rotations
        grid.claim(self._serial)
        spec = grid.cover(lo, hi, (self.embedding.shape[0] + 1) // 2, cfg)
        if self._masked is None:
            self._masked = masked_radar(self.embedding, cfg)
        i0 = lo - grid.first
        step = math.radians(cfg.rotation_step_deg)
        zero = np.zeros(2)
        for i in range(i0, i0 + 2 * cfg.rotation_steps + 1):
            if not grid.done[i]:  # one angle at a time: already computed neighbours are not redone
                rotated_spectra(self._masked, np.array([(i + grid.first) * step]), zero, cfg,
                                spec[i:i + 1], grid.energy[i:i + 1])
                grid.done[i] = True
        if grid.mask is None:
            mask = disc_mask(zero, cfg)
            grid.mask = (_dft(mask), max(float(mask.sum()), 1.0))
        sl = slice(i0, i0 + 2 * cfg.rotation_steps + 1)
        return RadarSide(spec[sl], grid.energy[sl], *grid.mask)

    def side(self, phi: float, g_frac: tuple[float, float]) -> RadarSide:
        # Keyed to 1e-9 (m, rad): equal placements are those the matcher computes from equal poses.
        key = (round(phi, 9), round(g_frac[0], 9), round(g_frac[1], 9))
        hit = self._sides.get(key)
        if hit is None:
            hit = radar_side(self.embedding, phi, np.asarray(g_frac, dtype=np.float64), self.cfg)
            if len(self._sides) >= self.keep:
                self._sides.pop(next(iter(self._sides)))
            self._sides[key] = hit
        return hit


class Matcher:
    """Online matcher: keeps one embedded map window (the anchor) and matches scans against it.

    A window is any square image of at least `fft_px` + 2 pixels (the tracker's are `anchor_px`;
    verification's smaller, `VerificationConfig.window_px`): a prediction may lie as far from its
    anchor as the window's margin beyond `fft_px` allows, at most `reanchor_distance_m`.
    """

    def __init__(self, embedder, cfg: MatcherConfig | None = None) -> None:
        self.embedder = embedder
        self.cfg = cfg or MatcherConfig()
        self.anchor: Pose2 | None = None
        self._map_side: MapSide | None = None  # the embedded window, prepared for the search
        self._rotations = RotationGrid()  # shared by the scans it embeds (`EmbeddedScan.grid_side`)
        self.windows_embedded = 0

    def has_map(self) -> bool:
        return self._map_side is not None

    def reach_m(self) -> float:
        """How far (m, per axis) a prediction may lie from the anchor: the window's margin around
        the correlation canvas (less a pixel for rounding), at most `reanchor_distance_m`."""
        return 0.0 if self._map_side is None else self._reach_of(self._map_side.size)

    def _reach_of(self, size_px: int) -> float:
        """`reach_m` of a window `size_px` wide."""
        margin_px = (size_px - self.cfg.fft_px) // 2 - 1
        return min(self.cfg.reanchor_distance_m, margin_px * self.cfg.resolution_m)

    def needs_map(self, predicted: Pose2) -> bool:
        """True when there is no window or `predicted` (radar pose, map frame) left the anchor's reach."""
        if self.anchor is None or self._map_side is None:
            return True
        return not self.within_reach(self.anchor, self._map_side.size, predicted)

    def within_reach(self, anchor: Pose2, size_px: int, pose: Pose2) -> bool:
        """Whether a window of `size_px` centred at `anchor` serves radar pose `pose` (both map
        frame): within `reach_m`'s margin per axis and `reanchor_yaw_deg`."""
        g = anchor.inverse() @ pose
        return (max(abs(g.x), abs(g.y)) <= self._reach_of(size_px)
                and abs(math.degrees(g.yaw)) <= self.cfg.reanchor_yaw_deg)

    @property
    def map_side(self) -> MapSide | None:
        """The embedded window, prepared for the search (None without one)."""
        return self._map_side

    def embed_window(self, window: np.ndarray) -> np.ndarray:
        """A map window (square, at least fft_px + 2 pixels, BEV convention) checked and embedded
        -> (C, W, W); `set_embedded_map` takes it."""
        window = np.asarray(window, dtype=np.float32)
        n = self.cfg.fft_px
        if window.ndim != 2 or window.shape[0] != window.shape[1] or window.shape[0] < n + 2:
            raise BadInputError(f"map window must be square and at least {n + 2} pixels at "
                                f"{self.cfg.resolution_m} m ({self.cfg.anchor_px} for tracking), got {window.shape}")
        if not np.all(np.isfinite(window)):
            raise BadInputError("map window contains NaN or infinite values")
        return self.embedder.embed(window, "map")

    def set_map(self, window: np.ndarray, anchor: Pose2) -> None:
        """Embed a map window (BEV convention, centred at `anchor`, map frame; `embed_window`)."""
        self.set_embedded_map(self.embed_window(window), anchor)

    def set_embedded_map(self, embedding: np.ndarray, anchor: Pose2) -> None:
        """Use an already embedded window (`embed_window`'s output) centred at `anchor`."""
        self._map_side = MapSide.of(embedding)
        self.anchor = anchor
        self.windows_embedded += 1

    def set_map_side(self, side: MapSide, anchor: Pose2) -> None:
        """Use a window embedded and prepared elsewhere (`tracking.window_embeddings`), centred at
        `anchor` (radar pose, map frame); its width must be at least fft_px + 2."""
        if side.size < self.cfg.fft_px + 2:
            raise BadInputError(f"map window must be at least {self.cfg.fft_px + 2} pixels wide, got {side.size}")
        self._map_side = side
        self.anchor = anchor

    def clear_map(self) -> None:
        self._map_side = None
        self.anchor = None

    def embed_scan(self, radar_bev: np.ndarray) -> EmbeddedScan:
        """A radar BEV (radar_px square, radar frame) checked and embedded, for `match`."""
        bev = np.asarray(radar_bev, dtype=np.float32)
        if bev.shape != (self.cfg.radar_px, self.cfg.radar_px):
            raise BadInputError(f"radar BEV must be {self.cfg.radar_px} x {self.cfg.radar_px}, got {bev.shape}")
        return EmbeddedScan(self.embedder.embed(bev, "radar"), self.cfg, rotations=self._rotations)

    def match(self, radar: np.ndarray | EmbeddedScan, predicted: Pose2, snap: bool = False) -> MatchResult:
        """Match a radar BEV (radar_px square, radar frame), or a scan already embedded
        (`embed_scan`: the network runs once for several matches), around `predicted` (radar pose,
        map frame). `snap`: search around the pose nearest `predicted` on the window's pixel grid
        and the rotation grid instead (at most half a pixel and half a rotation step away, well
        inside the search range), so that matches of one scan share its radar side
        (`EmbeddedScan.grid_side`; verification matches one scan at up to 30 poses)."""
        t0 = time.perf_counter()
        cfg = self.cfg
        if self._map_side is None or self.anchor is None:
            raise BadInputError("matcher has no map window: call set_map first")
        scan = radar if isinstance(radar, EmbeddedScan) else self.embed_scan(radar)
        g = self.anchor.inverse() @ predicted
        res, n, a = cfg.resolution_m, cfg.fft_px, self._map_side.size
        i_r, i_c = int(round(-g.x / res)), int(round(-g.y / res))
        m0r, m0c = (a - n) // 2 + i_r, (a - n) // 2 + i_c
        if not (0 <= m0r <= a - n and 0 <= m0c <= a - n):
            raise BadInputError(f"predicted pose is {g.x:.1f}, {g.y:.1f} m from the map window centre: outside the window")
        if snap:
            k = int(round(math.degrees(g.yaw) / cfg.rotation_step_deg))
            g = Pose2(-i_r * res, -i_c * res, k * math.radians(cfg.rotation_step_deg))
            predicted = self.anchor @ g
            side = scan.grid_side(k)
        else:
            side = scan.side(g.yaw, (g.x + i_r * res, g.y + i_c * res))
        d = map_distances(side, self._map_side.crop(m0r, m0c, n), cfg)
        temp = self.embedder.temperature
        if temp is None:  # handcrafted: scale by this scan's own spread of distances
            temp = max(float(self.embedder.spread_fraction * (np.median(d) - d.min())), 1e-9)
        post = posterior(d, temp, g.yaw, cfg)
        mean, cov = post.mean, post.cov
        # Edge test on the posterior mean (mass near the search border), and with peak_offset on
        # the reported peak too.
        edge = cfg.near_search_edge(mean)
        if cfg.peak_offset:
            peak = refined_peak(d, post.offsets, cfg)
            # A best candidate on the border is no local optimum (the true one may lie beyond the
            # range): a look-alike one street-period along a corridor shows up like this.
            edge = edge or cfg.near_search_edge(peak)
            cov = cov + np.outer(mean - peak, mean - peak)  # second moment about the peak
            mean = peak
        # A candidate grid cannot resolve below its own spacing: floor the variances accordingly.
        floor = np.diag([(res ** 2) / 12.0, (res ** 2) / 12.0, math.radians(cfg.rotation_step_deg) ** 2 / 12.0])
        cov = 0.5 * (cov + cov.T) + floor
        p = post.prob.reshape(-1)
        entropy = float(-(p * np.log(np.maximum(p, 1e-30))).sum())
        confidence = 1.0 - entropy / math.log(p.size)
        offset = Pose2(float(mean[0]), float(mean[1]), float(mean[2]))
        return MatchResult(mean, cov, predicted @ offset, float(d.min()), confidence, edge,
                           (time.perf_counter() - t0) * 1000.0)
