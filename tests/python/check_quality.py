"""Recomputes the worst-frame quality columns of an exported dataset by an independent path.

usage: check_quality.py DATASET_DIR MODEL.npz [--voxel M] [--max N] [--segments T,H] [--hand SIDE] [--json]

Shares no code with the stages: the body is posed by the numpy SMPL-X forward pass of
examples/read_dataset.py (with pose correctives); the grasping hand is the set of vertices whose
largest skinning weight is that side's wrist or finger joints; "inside the object" is the
generalised winding number of the object's triangles (>= 0.5) instead of the stages'
pseudo-normal signed distance, and its depth an exact point-triangle distance in numpy; the
scene's occupancy is rebuilt from the exported scene GLB by sampling every occupying triangle
(labels other than unlabelled, floor, floor mat, ceiling) at 1/8 of a voxel onto the stages'
grid (`--voxel` voxels, the run's `voxel_m`, from the scene's bounding-box minimum, z from 0 to
2.2 m) and filling every
voxel below an occupied one.

A dataset exported before these columns existed (no `walk_frames`, `hand`, ... in its
sequences table) is measured all the same, with the transition and hold lengths of
`--segments` and the hand of `--hand`, and nothing to compare: the summary is then the
independent figures alone.

For every sequence it compares, with the tolerances below, the sequences table's
held/transition hand-in-object share (worst frame), the deepest vertex inside the object, and
the scene share of the worst frame per segment. Exits 1 on a disagreement, or when no sequence
was checked. Prints per sequence the pairs, and a summary (means and worst cases).
"""
import argparse
import json
import os
import sys

import numpy as np
import pyarrow.parquet as pq

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "examples"))
from read_dataset import POSE_KEYS, smplx_forward  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from check_sequence_glb import accessor, load_glb  # noqa: E402

# Tolerances: percentage points of a share; cm of a depth.
TOL_SHARE = 0.5
TOL_DEPTH_CM = 0.05
MAX_HEIGHT = 2.2
FREE_LABELS = {0, 2, 20, 22}
WRIST = {"left": 20, "right": 21}
FINGERS = {"left": range(25, 40), "right": range(40, 55)}


def glb_mesh(path):
    """Positions (as stored: z up), triangles and per-vertex labels of a one-mesh GLB."""
    doc, binary = load_glb(path)
    prim = doc["meshes"][0]["primitives"][0]
    pos = accessor(doc, binary, prim["attributes"]["POSITION"])
    tri = accessor(doc, binary, prim["indices"]).astype(np.int64).reshape(-1, 3)
    lab = prim["attributes"].get("_LABEL")
    labels = accessor(doc, binary, lab)[:, 0].astype(np.int64) if lab is not None else None
    return pos, tri, labels


def winding(points, tris):
    """Generalised winding number of each point with respect to the triangles (n,3,3)."""
    out = np.zeros(len(points))
    for s in range(0, len(points), 256):
        p = points[s : s + 256, None, None, :]
        abc = tris[None, :, :, :] - p
        la = np.linalg.norm(abc, axis=-1)
        a, b, c = abc[..., 0, :], abc[..., 1, :], abc[..., 2, :]
        det = np.einsum("...i,...i", a, np.cross(b, c))
        d = (la[..., 0] * la[..., 1] * la[..., 2] + np.einsum("...i,...i", a, b) * la[..., 2]
             + np.einsum("...i,...i", b, c) * la[..., 0] + np.einsum("...i,...i", c, a) * la[..., 1])
        out[s : s + 256] = (2 * np.arctan2(det, d)).sum(axis=-1) / (4 * np.pi)
    return out


def point_triangle_distance(p, tris):
    """Distance of each point to the nearest triangle (exact, Ericson's closest point)."""
    best = np.full(len(p), np.inf)
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    for i, q in enumerate(p):
        ab, ac, ap = b - a, c - a, q - a
        d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
        bp = q - b
        d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
        cp = q - c
        d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
        va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
        denom = va + vb + vc
        v = np.divide(vb, denom, out=np.zeros_like(denom), where=denom != 0)
        w = np.divide(vc, denom, out=np.zeros_like(denom), where=denom != 0)
        closest = a + ab * v[:, None] + ac * w[:, None]
        # Regions outside the face: vertices and edges.
        cand = [a, b, c]
        for (s0, s1) in [(a, b), (b, c), (c, a)]:
            e = s1 - s0
            t = np.clip(np.einsum("ij,ij->i", q - s0, e) / np.maximum(np.einsum("ij,ij->i", e, e), 1e-30), 0, 1)
            cand.append(s0 + e * t[:, None])
        inside_face = (va >= 0) & (vb >= 0) & (vc >= 0) & (denom > 0)
        dist = np.min([np.linalg.norm(x - q, axis=1) for x in cand], axis=0)
        dist = np.where(inside_face, np.minimum(dist, np.linalg.norm(closest - q, axis=1)), dist)
        best[i] = dist.min()
    return best


def occupancy(pos, tri, labels, VOXEL):
    """The occupied voxels (bool [nx, ny, nz]) and the grid's origin."""
    lo = np.array([pos[:, 0].min(), pos[:, 1].min(), 0.0])
    hi = np.array([pos[:, 0].max(), pos[:, 1].max(), MAX_HEIGHT])
    dims = np.maximum(np.ceil((hi - lo) / VOXEL).astype(int), 1)
    occ = np.zeros(dims, dtype=bool)
    keep = tri if labels is None else tri[~np.isin(labels[tri], list(FREE_LABELS)).any(axis=1)]
    t = pos[keep]
    step = VOXEL / 8
    longest = np.max(np.linalg.norm(t - np.roll(t, 1, axis=1), axis=2), axis=1)
    subdiv = np.ceil(longest / step).astype(int) + 1
    # Triangles with the same subdivision sampled together: barycentric grid points.
    for n in np.unique(subdiv):
        group = t[subdiv == n]
        u, v = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
        m = (u + v) <= 1
        u, v = u[m], v[m]
        a, b, c = group[:, 0], group[:, 1], group[:, 2]
        for s0 in range(0, len(group), max(1, 200000 // len(u))):
            sl = slice(s0, s0 + max(1, 200000 // len(u)))
            pts = a[sl, None] + u[None, :, None] * (b[sl] - a[sl])[:, None] + v[None, :, None] * (c[sl] - a[sl])[:, None]
            idx = np.floor((pts.reshape(-1, 3) - lo) / VOXEL).astype(int)
            ok = ((idx >= 0) & (idx < dims)).all(axis=1)
            occ[idx[ok, 0], idx[ok, 1], idx[ok, 2]] = True
    # Fill below: a voxel under an occupied one is occupied.
    occ = np.flip(np.logical_or.accumulate(np.flip(occ, axis=2), axis=2), axis=2)
    return occ, lo, dims


def scene_share(verts, occ, lo, dims, VOXEL):
    idx = np.floor((verts - lo) / VOXEL).astype(int)
    ok = ((idx >= 0) & (idx < dims)).all(axis=1)
    hit = np.zeros(len(verts), dtype=bool)
    hit[ok] = occ[idx[ok, 0], idx[ok, 1], idx[ok, 2]]
    return 100.0 * hit.mean()


def rot_z(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def quat_matrix(q):
    """Rotation matrix of the quaternion (x, y, z, w)."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset")
    ap.add_argument("model")
    ap.add_argument("--voxel", type=float, default=0.02, help="occupancy voxel of the run (its voxel_m), m")
    ap.add_argument("--max", type=int, default=0, help="check at most this many sequences per split (0: all)")
    ap.add_argument("--segments", default="30,10", help="transition,hold frames where the table has no segment columns")
    ap.add_argument("--hand", default="right", help="the grasping hand where the table has no hand column")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    model = dict(np.load(a.model, allow_pickle=False))
    dominant = model["weights"].argmax(axis=1)
    hands = {s: np.where(np.isin(dominant, [WRIST[s], *FINGERS[s]]))[0] for s in WRIST}
    rows, bad = [], []
    for split in ["train", "val", "test"]:
        sp = os.path.join(a.dataset, split)
        if not os.path.exists(os.path.join(sp, "sequences.parquet")):
            continue
        seqs = pq.read_table(os.path.join(sp, "sequences.parquet")).to_pylist()
        frames = pq.read_table(os.path.join(sp, "frames.parquet")).to_pylist()
        scenes = {}
        for s in seqs[: a.max or None]:
            fr = [f for f in frames if f["sequence_id"] == s["sequence_id"]]
            fr.sort(key=lambda f: f["frame"])
            if s["scene"] not in scenes:
                pos, tri, labels = glb_mesh(os.path.join(sp, "scenes", s["scene"] + ".glb"))
                scenes[s["scene"]] = occupancy(pos, tri, labels, a.voxel)
            occ, lo, dims = scenes[s["scene"]]
            opos, otri, _ = glb_mesh(os.path.join(sp, "objects", s["object"] + ".glb"))
            R, t = rot_z(s["object_yaw"]), np.array(s["object_translation"])
            if s.get("object_tilt") is not None:  # the resting pose's tilt comes before the yaw
                R = R @ quat_matrix(s["object_tilt"])
            obj_tris = (opos @ R.T + t)[otri]
            side = s.get("hand", a.hand)
            hand = hands[side] if side in hands else np.concatenate([hands["left"], hands["right"]])
            seg_t, seg_h = (int(x) for x in a.segments.split(","))
            w = s["walk_frames"] if s.get("walk_frames") is not None else len(fr) - seg_t - seg_h
            tr = s["transition_frames"] if s.get("transition_frames") is not None else seg_t
            segs = {"walk": range(0, w), "transition": range(w, w + tr), "held": range(w + tr, len(fr))}
            share = {k: [] for k in segs}
            hand_share = {"transition": [], "held": []}
            depth = 0.0
            for i, f in enumerate(fr):
                pose = np.concatenate([np.asarray(f[k], dtype=np.float64) for k in POSE_KEYS])
                verts, _ = smplx_forward(model, np.asarray(f["betas"], dtype=np.float64), pose, np.asarray(f["transl"], dtype=np.float64))
                seg = next(k for k, r in segs.items() if i in r)
                share[seg].append(scene_share(verts, occ, lo, dims, a.voxel))
                lo_o, hi_o = obj_tris.reshape(-1, 3).min(axis=0) - 1e-3, obj_tris.reshape(-1, 3).max(axis=0) + 1e-3
                near = np.where(((verts >= lo_o) & (verts <= hi_o)).all(axis=1))[0]
                inside = near[winding(verts[near], obj_tris) >= 0.5] if len(near) else near
                if seg != "walk":
                    hand_share[seg].append(100.0 * np.isin(hand, inside).sum() / len(hand))
                if len(inside):
                    depth = max(depth, point_triangle_distance(verts[inside], obj_tris).max())
            got = {
                "held_object_penetration_hand_max_pct": max(hand_share["held"], default=0.0),
                "transition_object_penetration_hand_max_pct": max(hand_share["transition"], default=0.0),
                "object_penetration_depth_max_cm": 100.0 * depth,
                **{f"{k}_scene_penetration_max_pct": max(v, default=0.0) for k, v in share.items()},
            }
            row = {"sequence_id": s["sequence_id"], "split": split}
            for k, v in got.items():
                tol = TOL_DEPTH_CM if k.endswith("_cm") else TOL_SHARE
                row[k] = (round(v, 4), s.get(k))
                if k not in s:
                    continue
                if s[k] is None or abs(v - s[k]) > tol:
                    bad.append(f"{s['sequence_id']}: {k}: independent {v:.4f}, audit {s[k]} (tolerance {tol})")
            rows.append(row)
    summary = {}
    for k in rows[0] if rows else []:
        if k in ("sequence_id", "split"):
            continue
        ind = np.array([r[k][0] for r in rows])
        entry = {"independent_mean": float(ind.mean()), "independent_p90": float(np.percentile(ind, 90)), "independent_max": float(ind.max())}
        d = [abs(r[k][0] - r[k][1]) for r in rows if r[k][1] is not None]
        if d:
            entry["audit_mean"] = float(np.mean([r[k][1] for r in rows if r[k][1] is not None]))
            entry["largest_difference"] = float(max(d))
        summary[k] = entry
    if a.json:
        print(json.dumps({"sequences": len(rows), "summary": summary, "disagreements": bad}, indent=1))
    else:
        for r in rows:
            print(r)
        print(f"{len(rows)} sequences checked")
        for k, v in summary.items():
            print(f"{k}: {v}")
    if not rows:
        print("no sequence to check", file=sys.stderr)
        return 1
    for b in bad:
        print(b, file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
