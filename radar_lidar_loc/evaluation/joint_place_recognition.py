"""One network for both jobs (issue 18, item 5): the joint place-recognition head
(`training.joint_place_recognition`) measured against the separate place-recognition network.

On a map store and a query drive (held-out seeds >= 1000, or the real Oxford sample): Recall@1
at 3 m of every radar query with a keyframe within 3 m, with the separate network
(`GlobalLocalizer`, as shipped) and with the joint head (the map's keyframe windows embedded by
the tracking net, the query's raw 256 px BEV too), and, every `verify_every`-th query, the verified
answer of each: the same `HypothesisVerifier` (shipped settings, the tracking net that is also the
joint head's backbone) checks the top candidates of either. docs/place_recognition.md, "One
network for both jobs".

    python -m radar_lidar_loc.evaluation.joint_place_recognition --map MAP --query SESSION \\
        --head HEAD.pt [--verify-every 16] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from radar_lidar_loc.errors import BadInputError, RllError
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.training.joint_place_recognition import IMAGE_PX, RESOLUTION_M, tracking_embedder


def compare(map_dir: Path, query_dir: Path, head_weights: Path, verify_every: int = 16,
            threshold_m: float = 3.0, progress: bool = True) -> dict:
    """Recall@1 of the separate network and of the joint head on one map and query drive
    (module docstring) -> figures per method: R2L, the verified rows, per-query times (ms)."""
    from scipy.spatial import cKDTree
    from tqdm import tqdm

    from radar_lidar_loc.datasets.session import Session
    from radar_lidar_loc.mapping.store import MapStore
    from radar_lidar_loc.place_recognition.index import DescriptorIndex
    from radar_lidar_loc.place_recognition.joint_model import JointHeadModel
    from radar_lidar_loc.place_recognition.localizer import GlobalLocalizer, ranked_answer
    from radar_lidar_loc.tracking.bev import radar_bev
    from radar_lidar_loc.tracking.localizer import LocalizerConfig, make_verifier
    from radar_lidar_loc.tracking.map_window import MapWindowConfig, binary_window

    store, session = MapStore(map_dir), Session(query_dir)
    b2r = session.info.base_to_radar
    r2b = b2r.inverse()
    embedder = tracking_embedder()
    verifier = make_verifier(store, LocalizerConfig(), b2r, embedder) if verify_every else None
    gl = GlobalLocalizer(store, None, verifier=verifier)
    if verifier is not None:
        verifier.prepare(embed=True)  # the precomputed windows, as the global_localizer node sets them up
    joint = JointHeadModel(head_weights)
    kd = store.keyframe_data()
    wc = MapWindowConfig()
    t0 = time.perf_counter()
    # The joint head's keyframe images are windows at the keyframes' radar poses, in that frame.
    kf_radar = np.array([(Pose2.from_array(p) @ b2r).as_array() for p in kd.poses])
    with_image = joint.config.image_channel
    feats = []
    for p in tqdm([Pose2.from_array(r) for r in kf_radar], desc="keyframe windows", file=sys.stderr,
                  disable=not progress):
        window = binary_window(store, p, IMAGE_PX, RESOLUTION_M, wc.supersample, wc.threshold)
        feats.append(joint.features(embedder.embed(window, "map"), RESOLUTION_M, window if with_image else None))
    db_emb, db_desc = joint.describe_features(np.stack(feats))
    db_index = DescriptorIndex(db_desc)
    db_s = time.perf_counter() - t0
    db_xy = kd.poses[:, :2]
    tree = cKDTree(db_xy)
    cfg = gl.config
    rows: dict = {m: {"hits": 0, "ms": [], "v_hits": 0, "v_answered": 0, "v_ms": []} for m in ("separate", "joint")}
    # The joint answer after the tracking pass (features, head, descriptor, search, the top-k's
    # yaws): what it adds where the verification embeds the scan anyway.
    head_ms: list[float] = []
    n = nv = 0
    for i, frame in enumerate(tqdm(session.radar_frames(), total=len(session), desc="radar queries", file=sys.stderr,
                                   disable=not progress)):
        if frame.gt is None:
            continue
        truth = frame.gt @ b2r
        if tree.query((truth.x, truth.y))[0] > threshold_m:
            continue
        n += 1
        t = time.perf_counter()
        gp_sep = gl.localize_image(gl.model.radar_image(frame.scan), b2r)
        rows["separate"]["ms"].append((time.perf_counter() - t) * 1e3)
        t = time.perf_counter()
        bev = radar_bev(frame.scan, RESOLUTION_M, IMAGE_PX)
        q_embedding = embedder.embed(bev, "radar")
        t_net = time.perf_counter()
        q_emb, q_desc = joint.describe([q_embedding], RESOLUTION_M, [bev] if with_image else None)
        idx, dist = db_index.search(q_desc[0], cfg.top_k)
        gp_joint = ranked_answer(q_emb[0], idx, dist, kd.ids, kf_radar, kd.poses, db_emb, r2b, cfg, t)
        done = time.perf_counter()
        rows["joint"]["ms"].append((done - t) * 1e3)
        head_ms.append((done - t_net) * 1e3)
        for name, gp in (("separate", gp_sep), ("joint", gp_joint)):
            rows[name]["hits"] += int(gp.pose.distance(frame.gt) <= threshold_m)
        if verifier is not None and i % verify_every == 0:
            nv += 1
            for name, gp in (("separate", gp_sep), ("joint", gp_joint)):
                t = time.perf_counter()
                ans = gl.verify(frame.scan, gp, b2r)
                rows[name]["v_ms"].append((time.perf_counter() - t) * 1e3)
                if ans.confident:
                    rows[name]["v_answered"] += 1
                    rows[name]["v_hits"] += int(ans.pose.distance(frame.gt) <= threshold_m)
    if n == 0:
        raise BadInputError(f"query drive {query_dir} has no radar scan within {threshold_m} m of a keyframe")
    out: dict = {"map": str(map_dir), "query": str(query_dir), "head": str(head_weights), "queries": n,
                 "verified_queries": nv, "keyframes": len(db_xy), "joint_database_s": round(db_s, 2), "methods": {}}
    for name, r in rows.items():
        m = {"R2L": round(100.0 * r["hits"] / n, 2), "descriptor_ms_median": round(float(np.median(r["ms"])), 2)}
        if name == "joint":
            m["head_ms_median"] = round(float(np.median(head_ms)), 2)
        if nv:
            m.update({"R2L_verified": round(100.0 * r["v_hits"] / nv, 2),
                      "answered_pct": round(100.0 * r["v_answered"] / nv, 2),
                      "verify_ms_median": round(float(np.median(r["v_ms"])), 1)})
        out["methods"][name] = m
    return out


def main(argv: list[str] | None = None) -> int:
    c = argparse.ArgumentParser(prog="python -m radar_lidar_loc.evaluation.joint_place_recognition",
                                description="compare the joint place-recognition head with the separate network")
    c.add_argument("--map", required=True)
    c.add_argument("--query", required=True, help="a query session (held-out seeds >= 1000 or the real sample)")
    c.add_argument("--head", required=True)
    c.add_argument("--verify-every", type=int, default=16)
    c.add_argument("--json", default="")
    args = c.parse_args(argv)
    try:
        result = compare(Path(args.map), Path(args.query), Path(args.head), args.verify_every)
    except RllError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
