"""Reads a mogras dataset split with pyarrow and poses one frame of the body with numpy.

usage: python examples/read_dataset.py DATASET_DIR --model SMPLX_NEUTRAL.npz [--split train]

The frames table uses the SMPL-X parameter names (global_orient, body_pose, jaw_pose,
leye_pose, reye_pose, left_hand_pose, right_hand_pose as full axis-angle, betas, transl),
so the `smplx` package reads it the same way:
    smplx.create(model_dir, model_type="smplx", use_pca=False, flat_hand_mean=True)(**params)
Here the forward pass is written out in numpy so that the example needs no extra package.
"""
import argparse
import sys

import numpy as np
import pyarrow.parquet as pq

POSE_KEYS = ["global_orient", "body_pose", "jaw_pose", "leye_pose", "reye_pose", "left_hand_pose", "right_hand_pose"]


def rodrigues(aa):
    angle = np.linalg.norm(aa, axis=-1, keepdims=True)
    k = aa / np.where(angle < 1e-12, 1.0, angle)
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    z = np.zeros_like(kx)
    K = np.stack([z, -kz, ky, kz, z, -kx, -ky, kx, z], axis=-1).reshape(aa.shape[:-1] + (3, 3))
    s, c = np.sin(angle)[..., None], np.cos(angle)[..., None]
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def smplx_forward(model, betas, full_pose, transl):
    """SMPL-X LBS for one frame: vertices (V x 3) and joints (J x 3)."""
    v_template = model["v_template"].astype(np.float64)
    shapedirs = model["shapedirs"].astype(np.float64)
    n_shape = 300 if shapedirs.shape[2] >= 400 else shapedirs.shape[2] // 2
    b = np.zeros(n_shape)
    b[: min(n_shape, betas.size)] = betas[:n_shape]
    v_shaped = v_template + shapedirs[:, :, :n_shape] @ b
    J = model["J_regressor"].astype(np.float64) @ v_shaped
    parents = model["kintree_table"][0].astype(np.int64)
    R = rodrigues(full_pose.reshape(-1, 3))
    v_posed = v_shaped + (model["posedirs"].reshape(len(v_shaped) * 3, -1) @ (R[1:] - np.eye(3)).reshape(-1)).reshape(-1, 3)
    world = np.zeros((len(J), 4, 4))
    for j in range(len(J)):
        local = np.eye(4)
        local[:3, :3] = R[j]
        local[:3, 3] = J[j] - (J[parents[j]] if j > 0 else 0)
        world[j] = local if j == 0 else world[parents[j]] @ local
    A = world.copy()
    A[:, :3, 3] -= np.einsum("jab,jb->ja", world[:, :3, :3], J)
    T = np.einsum("vj,jab->vab", model["weights"].astype(np.float64), A)
    verts = np.einsum("vab,vb->va", T[:, :3, :3], v_posed) + T[:, :3, 3]
    return verts + transl, world[:, :3, 3] + transl


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset")
    ap.add_argument("--model", required=True)
    ap.add_argument("--split", default=None, help="train, val or test (default: the first with sequences)")
    a = ap.parse_args()
    splits = [a.split] if a.split else ["train", "val", "test"]
    for split in splits:
        seqs = pq.read_table(f"{a.dataset}/{split}/sequences.parquet")
        if seqs.num_rows:
            break
    else:
        sys.exit(f"{a.dataset}: no sequences in {splits}")
    frames = pq.read_table(f"{a.dataset}/{split}/frames.parquet").to_pydict()
    seq_id = seqs.column("sequence_id")[0].as_py()
    rows = [i for i, s in enumerate(frames["sequence_id"]) if s == seq_id]
    print(f"split {split}: {seqs.num_rows} sequences, {len(frames['frame'])} frames; sequence {seq_id}: {len(rows)} frames")
    i = rows[0]
    full_pose = np.concatenate([np.asarray(frames[k][i], dtype=np.float64) for k in POSE_KEYS])
    assert full_pose.size == 165, full_pose.size
    model = np.load(a.model)
    verts, joints = smplx_forward(model, np.asarray(frames["betas"][i]), full_pose, np.asarray(frames["transl"][i]))
    pelvis = joints[0]
    lowest = verts[:, 2].min()
    print(f"posed frame 0 of {seq_id}: {len(verts)} vertices, pelvis at {np.round(pelvis, 3).tolist()} m, lowest vertex z = {lowest:.3f} m")
    if not (0.5 < pelvis[2] - lowest < 1.3):
        sys.exit(f"implausible pose: pelvis {pelvis[2] - lowest:.2f} m above the lowest vertex")


if __name__ == "__main__":
    main()
