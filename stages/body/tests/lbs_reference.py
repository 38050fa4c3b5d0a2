"""Reference SMPL-X forward pass in numpy, following the formulas of the public smplx `lbs`:
shape and expression blend, joint regression, posedirs on vec(R_j - I) of the non-root joints
(row-major), forward kinematics over kintree_table, linear blend skinning, transl.

usage: lbs_reference.py MODEL.npz INPUTS.npz OUTPUT.npz
INPUTS holds betas (B), expression (E), poses (N x 3J), transl (N x 3).
OUTPUT gets vertices (N x V x 3) and joints (N x J x 3)."""
import sys
import numpy as np


def rodrigues(aa):
    angle = np.linalg.norm(aa, axis=-1, keepdims=True)
    safe = np.where(angle < 1e-12, 1.0, angle)
    k = aa / safe
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    zero = np.zeros_like(kx)
    K = np.stack([zero, -kz, ky, kz, zero, -kx, -ky, kx, zero], axis=-1).reshape(aa.shape[:-1] + (3, 3))
    s = np.sin(angle)[..., None]
    c = np.cos(angle)[..., None]
    R = np.eye(3) + s * K + (1 - c) * (K @ K)
    return np.where((angle < 1e-12)[..., None], np.eye(3), R)


def split(total):
    if total >= 400:
        return 300, 100
    return total // 2, total // 2


def main():
    model = np.load(sys.argv[1])
    inputs = np.load(sys.argv[2])
    v_template = model["v_template"].astype(np.float64)
    shapedirs = model["shapedirs"].astype(np.float64)
    posedirs = model["posedirs"].astype(np.float64)
    J_regressor = model["J_regressor"].astype(np.float64)
    weights = model["weights"].astype(np.float64)
    parents = model["kintree_table"][0].astype(np.int64)
    V = v_template.shape[0]
    J = weights.shape[1]
    ns, ne = split(shapedirs.shape[2])
    betas = inputs["betas"].astype(np.float64)
    expression = inputs["expression"].astype(np.float64)
    poses = inputs["poses"].astype(np.float64)
    transl = inputs["transl"].astype(np.float64)
    N = poses.shape[0]

    coeffs = np.zeros(ns + ne)
    coeffs[: min(ns, betas.size)] = betas[:ns]
    coeffs[ns : ns + min(ne, expression.size)] = expression[:ne]
    v_shaped = v_template + np.einsum("vck,k->vc", shapedirs[:, :, : ns + ne], coeffs)
    J_rest = J_regressor @ v_shaped

    R = rodrigues(poses.reshape(N, J, 3))
    pose_feature = (R[:, 1:] - np.eye(3)).reshape(N, -1)
    posedirs_flat = posedirs.reshape(V * 3, -1).T
    v_posed = v_shaped[None] + (pose_feature @ posedirs_flat).reshape(N, V, 3)

    rel = J_rest.copy()
    rel[1:] -= J_rest[parents[1:]]
    local = np.zeros((N, J, 4, 4))
    local[:, :, :3, :3] = R
    local[:, :, :3, 3] = rel
    local[:, :, 3, 3] = 1.0
    world = [local[:, 0]]
    for j in range(1, J):
        world.append(world[parents[j]] @ local[:, j])
    world = np.stack(world, axis=1)
    joints = world[:, :, :3, 3]
    A = world.copy()
    A[:, :, :3, 3] -= np.einsum("njab,jb->nja", world[:, :, :3, :3], J_rest)
    T = np.einsum("vj,njab->nvab", weights, A)
    vh = np.concatenate([v_posed, np.ones((N, V, 1))], axis=-1)
    verts = np.einsum("nvab,nvb->nva", T, vh)[..., :3] + transl[:, None]
    np.savez(sys.argv[3], vertices=verts, joints=joints + transl[:, None])


if __name__ == "__main__":
    main()
