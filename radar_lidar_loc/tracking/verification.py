"""Verification of global-localization hypotheses with the tracking matcher.

A global answer (`GlobalPose`: its pose, then its other candidates, up to `candidates` distinct
places) is checked place by place: the map window at the place, the scan matched there (once more
from the matched pose when the first match lands at the search edge). A place passes with a match
off the edge and confidence at the bar: `min_confidence` (the global localizer's own), or `ratio`
x the track's running confidence baseline where that is lower. The best passing place is the
answer at its *matched* pose, with the match covariance (plus 0.5 m / 1 deg: the filter settles
over the next scans), unless another place more than `separation_m` away (passing or not) comes
within `ambiguity_ratio` of its confidence: the answer is ambiguous. Among such equally confident
places, the one whose strongest radar returns lie on the map best out to `agreement_radius_m`
(`tracking.map_agreement`, beyond the matcher's disc) is the answer when every other one reaches
less than `agreement_ratio` of its agreement and it clears the bar itself: a confident but wrong
global pose is thus refused. The tracker (`Localizer`, on every global answer) and the global
localizer (`GlobalLocalizer`'s verifier) use this one class.

"The map window at the place" is, where one serves it, a window the map had embedded before the
query (`tracking.window_embeddings`, `precomputed_px`; `prepare`), else one fetched and embedded
there, which later places of the same answer reuse where it reaches. Such windows rank the places;
an answer ranked in a precomputed window is matched once more in a window fetched at its place,
so its pose and covariance are those the verifier gives without precomputed windows. The matches
are centred on their window's pixel and rotation grid (`Matcher.match`'s `snap`), so the scan's
rotated spectra serve all its places.

Frames: poses are base_link in `map`; velocities base_link's (vx m/s, vy m/s, wz rad/s) in its own
frame during the scan (for the de-skew).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.radar import PolarScan
from radar_lidar_loc.tracking.map_agreement import map_agreement, strong_returns
from radar_lidar_loc.tracking.scan_matching import ScanMatcher
from radar_lidar_loc.tracking.window_embeddings import EAGER_ANCHORS, VerificationWindows, WindowEmbeddings

VERIFIED = "verified"
NONE_VERIFIED = "none_verified"
AMBIGUOUS = "ambiguous"
AGREEMENT_BELOW_BAR = "agreement_below_bar"  # the place the map agrees with best is below the bar


@dataclass
class VerificationConfig:
    """Settings of `HypothesisVerifier` (module docstring)."""

    # Validation-seed drives: 15 places from the descriptor's top 40 found the right place more
    # often than 10, also as the rival that stops a wrong answer (docs/place_recognition.md).
    candidates: int = 15
    # Window per place (pixels, square, divisible by 4; 0 = the tracker's anchor_px). A place's
    # window serves its two matches only, so it needs the correlation canvas (256 px), the second
    # match's shift (the search, 6 m = 12 px) and enough context that the U-Net's features near
    # the canvas edge do not see the window's zero padding, not the tracker's reanchoring margin.
    # 288 px refused one of 47 urban queries (seed 1001) that 384 verified (the match moved 0.1 m
    # and lost its map agreement); 320 px gave 384's matches: 320 (docs/performance.md).
    window_px: int = 320
    # Windows of this width embedded once per map at anchors along its keyframes and used for
    # the places they serve (`tracking.window_embeddings`; 0 = off: every place fetches and
    # embeds its own window). They are kept as their central window_px crops, which serve a place
    # within the matcher's reach of the crop (15.5 m at 320 px), each pixel with the context of
    # the wider window (docs/place_recognition.md).
    precomputed_px: int = 384
    ratio: float = 0.7
    min_confidence: float = 0.5
    separation_m: float = 10.0
    ambiguity_ratio: float = 0.8
    agreement_ratio: float = 0.9  # 0 = confidence alone decides
    agreement_radius_m: float = 100.0
    agreement_quantile: float = 0.97
    agreement_tolerance_px: int = 1

    def __post_init__(self) -> None:
        if self.window_px < 0 or self.window_px % 4:
            raise BadInputError(f"parameter 'verification.window_px' must be 0 or a positive multiple of 4, "
                                f"got {self.window_px}")
        if self.precomputed_px < 0 or self.precomputed_px % 4:
            raise BadInputError(f"parameter 'verification.precomputed_px' must be 0 or a positive multiple of 4, "
                                f"got {self.precomputed_px}")
        if self.candidates < 1:
            raise BadInputError(f"parameter 'verification.candidates' must be >= 1, got {self.candidates}")
        for name in ("ratio", "min_confidence"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise BadInputError(f"parameter 'verification.{name}' must be in [0, 1), got {getattr(self, name)}")
        if not 0.0 < self.ambiguity_ratio <= 1.0:
            raise BadInputError(f"parameter 'verification.ambiguity_ratio' must be in (0, 1], got {self.ambiguity_ratio}")
        if not 0.0 <= self.agreement_ratio <= 1.0:
            raise BadInputError(f"parameter 'verification.agreement_ratio' must be in [0, 1], got {self.agreement_ratio}")
        if self.separation_m <= 0 or self.agreement_radius_m <= 0 or not 0.0 < self.agreement_quantile < 1.0 \
                or self.agreement_tolerance_px < 0:
            raise BadInputError("parameters 'verification.separation_m' > 0, 'agreement_radius_m' > 0, "
                                "'agreement_quantile' in (0, 1) and 'agreement_tolerance_px' >= 0 are needed")

    def bar(self, baseline: float) -> float:
        """Confidence a verified place (and, while lost or on probation, a match) needs: the global
        localizer's own `min_confidence`, lower on drives whose matches are generally weaker (`ratio`
        x the running baseline; nan = none yet). A bar above the global localizer's refused right
        answers on streets that match less well than the baseline's."""
        if math.isnan(baseline):
            return self.min_confidence
        return min(self.ratio * baseline, self.min_confidence)


@dataclass(frozen=True)
class Verdict:
    """What verification made of a global answer.

    outcome: VERIFIED, NONE_VERIFIED, AMBIGUOUS or AGREEMENT_BELOW_BAR; need: the confidence bar;
    notes: one entry per place checked (and the map agreements when they decided); pose,
    covariance: the verified base_link pose in map and its 3x3 covariance (None unless verified);
    confidence: the chosen place's match confidence (nan when none matched off the edge);
    rivals: places that made it ambiguous.
    """

    outcome: str
    need: float
    notes: tuple[str, ...]
    pose: Pose2 | None = None
    covariance: np.ndarray | None = None
    confidence: float = float("nan")
    rivals: int = 0

    @property
    def accepted(self) -> bool:
        return self.outcome == VERIFIED

    @property
    def text(self) -> str:
        """One line for logs and /diagnostics."""
        places = "; ".join(self.notes)
        if self.outcome == VERIFIED:
            return f"verified (need confidence >= {self.need:.2f}): {places}"
        if self.outcome == AMBIGUOUS:
            return f"ambiguous: {self.rivals + 1} places match (need confidence >= {self.need:.2f}): {places}"
        if self.outcome == AGREEMENT_BELOW_BAR:
            return (f"no hypothesis verified: the place that agrees best with the map has confidence "
                    f"{self.confidence:.2f} < {self.need:.2f}: {places}")
        return f"no hypothesis verified (need confidence >= {self.need:.2f}): {places}"


class _Match(NamedTuple):
    """One place's match off the search edge: its confidence, the matched base pose and its
    covariance, the matched radar pose, whether a precomputed window was matched in, the place."""

    confidence: float
    pose: Pose2
    covariance: np.ndarray
    radar_pose: Pose2
    precomputed: bool
    place: Pose2


class HypothesisVerifier:
    """Checks global answers against the map with a `ScanMatcher` (module docstring)."""

    def __init__(self, scan_matcher: ScanMatcher, cfg: VerificationConfig | None = None) -> None:
        self.scan_matcher = scan_matcher
        self.cfg = cfg or VerificationConfig()
        self.windows: WindowEmbeddings | None = None  # those of the map source below
        self._windows_source: object = None

    def prepare(self, embed: bool = False) -> None:
        """Set up the precomputed windows of the current map source (`tracking.window_embeddings`;
        a source without keyframes, such as the tracker's `/map/local` window, has none; a new
        source replaces them). `embed`: also embed (or read from the map's cache) every window now,
        when the map has at most `EAGER_ANCHORS` anchors, as the nodes do at start-up: ~30 ms per
        anchor (~13 anchors per 100 m of urban keyframe trajectory) the first time a map is used
        with these weights; otherwise each is embedded when a verification first needs it."""
        src = self.scan_matcher.map.source
        if src is not self._windows_source:
            self._windows_source = src
            self.windows = None
            c = self.cfg
            width = c.window_px or self.scan_matcher.cfg.anchor_px
            if src is not None and c.precomputed_px > width:
                self.windows = WindowEmbeddings.for_map(src, self.scan_matcher, c.precomputed_px, width)
        if embed and self.windows is not None and len(self.windows) <= EAGER_ANCHORS:
            self.windows.embed_all()

    @property
    def base_to_radar(self) -> Pose2:
        return self.scan_matcher.base_to_radar

    def hypotheses(self, gp) -> list[Pose2]:
        """The global answer and its other candidates, one per place (2 m apart), best first."""
        poses = [gp.pose] + [c[2] for c in getattr(gp, "candidates", ()) or ()]
        out: list[Pose2] = []
        for p in poses:
            if all(p.distance(q) > 2.0 for q in out):
                out.append(p)
            if len(out) >= self.cfg.candidates:
                break
        return out

    def verify(self, scan: PolarScan, gp, velocity=None, baseline: float = float("nan")) -> Verdict:
        """Check `gp`'s hypotheses on `scan` (taken at `velocity`, None = standing; `baseline`: the
        track's running match confidence, nan = none) -> the verdict. The matcher is left without a
        window (its anchor would be at the last place: the track fetches its own)."""
        try:
            return self._verify(scan, gp, velocity, baseline)
        finally:
            self.scan_matcher.clear()

    def _verify(self, scan: PolarScan, gp, velocity, baseline: float) -> Verdict:
        sm, c = self.scan_matcher, self.cfg
        velocity = (0.0, 0.0, 0.0) if velocity is None else velocity
        need = c.bar(baseline)
        matched: list[_Match] = []
        notes = []
        # One scan: one BEV and one embedding for every place; each place's window is fetched at
        # the place itself, so every first match shares the radar side of the search too, and
        # the matches in a reused window or from an edge result, snapped to the window's pixel
        # and rotation grid, share its rotations.
        self.prepare()
        windows = VerificationWindows(sm.matcher, self.windows)
        embedded = sm.embed(sm.bev(scan, sm.cfg.radar_px, velocity))
        for hyp in self.hypotheses(gp):
            if not sm.covers(hyp):
                notes.append(f"({hyp.x:.1f}, {hyp.y:.1f}): no map there yet")
                continue
            match, pose, cov = sm.match_at(embedded, hyp, refine=True, window_px=c.window_px or None, snap=True,
                                           windows=windows)
            notes.append(f"({hyp.x:.1f}, {hyp.y:.1f}): confidence {match.confidence:.2f}"
                         + (" at edge" if match.at_edge else ""))
            if not match.at_edge:
                side = sm.matcher.map_side
                matched.append(_Match(match.confidence, pose, cov, match.pose,
                                      side is not None and side.precomputed, hyp))
        matched.sort(key=lambda t: -t.confidence)
        if not matched or matched[0].confidence < need:
            return Verdict(NONE_VERIFIED, need, tuple(notes), confidence=matched[0].confidence if matched else float("nan"))
        best = matched[0]
        # Rivals need not pass the bar themselves: a place elsewhere that fits nearly as well makes
        # the answer ambiguous either way (else raising the bar turns refusals into wrong answers).
        rivals = [t for t in matched[1:] if t.pose.distance(best.pose) > c.separation_m
                  and t.confidence >= c.ambiguity_ratio * best.confidence]
        if rivals and c.agreement_ratio > 0:
            # Places that match the matcher's disc about equally: the one whose strong returns lie on
            # the map clearly best out to agreement_radius_m is the answer (if it clears the bar).
            group = [best, *rivals]
            half = int(math.ceil(c.agreement_radius_m / sm.cfg.resolution_m))
            strong = strong_returns(sm.bev(scan, 2 * half, velocity), c.agreement_quantile)
            agreement = [map_agreement(strong, sm.window(t.radar_pose, strong.shape[0]), c.agreement_tolerance_px)
                         for t in group]
            notes.append("map agreement " + ", ".join(f"({t.pose.x:.1f}, {t.pose.y:.1f}) {a:.2f}"
                                                      for t, a in zip(group, agreement, strict=True)))
            k = int(np.argmax(agreement))
            best = group[k]
            rivals = [t for t, a in zip(group, agreement, strict=True)
                      if t is not best and t.pose.distance(best.pose) > c.separation_m
                      and a >= c.agreement_ratio * agreement[k]]
            if best.confidence < need:
                return Verdict(AGREEMENT_BELOW_BAR, need, tuple(notes), confidence=best.confidence)
        if rivals:
            return Verdict(AMBIGUOUS, need, tuple(notes), confidence=best.confidence, rivals=len(rivals))
        pose, cov = best.pose, best.covariance
        if best.precomputed:
            # The precomputed windows rank the places; the answer's pose and covariance are the
            # match the verifier makes without them: in a window fetched at the place. Their
            # windows lie off the place and turned by up to 20 deg, and on the 11 real Oxford
            # scans the poses matched in them lay 0.26 m (median) from the truth against 0.14 m
            # in windows at the place (docs/place_recognition.md).
            place = best.place
            radar = place @ sm.base_to_radar
            sm.matcher.set_map(sm.window(radar, c.window_px or sm.cfg.anchor_px), radar)
            again, again_pose, again_cov = sm.match_at(embedded, place, refine=True, window_px=c.window_px or None,
                                                       snap=True)
            if not again.at_edge:
                pose, cov = again_pose, again_cov
        cov = cov + np.diag([0.25, 0.25, math.radians(1.0) ** 2])
        return Verdict(VERIFIED, need, tuple(notes), pose, cov, best.confidence)
