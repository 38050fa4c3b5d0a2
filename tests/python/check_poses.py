"""An independent check of object_prep's topology, mass and resting poses, with trimesh.

usage: check_poses.py OBJECT.glb POSES.parquet WATERTIGHT(0|1) VOLUME_M3

OBJECT.glb is the mesh object_prep wrote (z up, in the frame its poses are given in) and
POSES.parquet its `object_poses` table. trimesh welds the vertices itself, decides
watertightness, computes the volume and the centre of mass, and runs
`trimesh.poses.compute_stable_poses` (its own convex hull, topple graph and probabilities).
Checks, each printing the figures it compared:
- watertight the same; volume within 1 %;
- the most probable pose: the same facet normal within 3 degrees, probability within 0.03;
- every trimesh pose at least 5 % probable has a pose of object_prep's within 3 degrees,
  probability within 0.05.
Exits non-zero, naming the file, on a mismatch.
"""
import sys

import numpy as np
import pyarrow.parquet as pq
import trimesh

ANGLE_DEG = 3.0


def main(glb, poses_path, watertight, volume):
    scene = trimesh.load(glb, force="mesh", process=False)
    mesh = trimesh.Trimesh(vertices=scene.vertices, faces=scene.faces, process=True)  # merges vertices
    mesh.merge_vertices()
    failures = []
    print(f"{glb}: trimesh watertight {mesh.is_watertight}, object_prep {bool(watertight)}")
    if mesh.is_watertight != bool(watertight):
        failures.append("watertightness differs")
    if mesh.is_watertight:
        print(f"  volume: trimesh {mesh.volume:.6e} m3, object_prep {volume:.6e} m3")
        if abs(mesh.volume - volume) > 0.01 * abs(mesh.volume):
            failures.append("volume differs by more than 1 %")

    t = pq.read_table(poses_path)
    ours_n = np.array([np.array(v, dtype=float) for v in t.column("normal").to_pylist()])
    ours_p = np.array(t.column("probability").to_pylist(), dtype=float)

    transforms, probs = trimesh.poses.compute_stable_poses(mesh)
    # A pose's transform puts the mesh on the plane z = 0: the facet it rests on faces -z
    # after it, so in the mesh's frame its normal is R^T (0, 0, -1).
    theirs_n = np.array([tr[:3, :3].T @ np.array([0.0, 0.0, -1.0]) for tr in transforms])
    theirs_p = np.asarray(probs, dtype=float)

    def nearest(n):
        cos = np.clip(ours_n @ n, -1.0, 1.0)
        k = int(np.argmax(cos))
        return k, float(np.degrees(np.arccos(cos[k])))

    top = int(np.argmax(theirs_p))
    k, angle = nearest(theirs_n[top])
    print(
        f"  most probable: trimesh p {theirs_p[top]:.4f} normal {np.round(theirs_n[top], 4)}; "
        f"object_prep p {ours_p[0]:.4f} normal {np.round(ours_n[0], 4)}; angle to the nearest {angle:.2f} deg"
    )
    if k != 0 or angle > ANGLE_DEG:
        failures.append(f"most probable pose differs (nearest is rank {k}, {angle:.2f} deg)")
    elif abs(theirs_p[top] - ours_p[0]) > 0.03:
        failures.append(f"most probable pose's probability differs: {theirs_p[top]:.4f} vs {ours_p[0]:.4f}")
    worst = 0.0
    for n, p in zip(theirs_n, theirs_p):
        if p < 0.05:
            continue
        k, angle = nearest(n)
        worst = max(worst, abs(p - ours_p[k]))
        if angle > ANGLE_DEG or abs(p - ours_p[k]) > 0.05:
            failures.append(f"trimesh pose p {p:.4f} normal {np.round(n, 4)}: nearest {angle:.2f} deg, p {ours_p[k]:.4f}")
    print(f"  poses >= 5 %: trimesh {int((theirs_p >= 0.05).sum())}, worst probability difference {worst:.4f}")
    if failures:
        for f in failures:
            print(f"{glb}: {f}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    if len(sys.argv) != 5:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4]))
