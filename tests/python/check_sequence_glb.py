"""Checks an exported sequence GLB against the dataset's SMPL-X parameters.

usage: check_sequence_glb.py SEQUENCE.glb FRAMES.parquet SEQUENCE_ID MODEL.npz

Evaluates the GLB's skin at frame 0 the way a glTF viewer does (joint node hierarchy, the
animation's frame-0 rotations and root translation, inverse bind matrices, 4 weights per
vertex), turns the result from glTF's y up back to z up, and compares it with SMPL-X linear
blend skinning of the same frame from frames.parquet (without pose correctives, which glTF
cannot express). Exits non-zero when they differ by more than 1 cm at any vertex.
"""
import json
import struct
import sys

import numpy as np
import pyarrow.parquet as pq

COMP = {5126: ("f", 4), 5123: ("H", 2), 5121: ("B", 1), 5125: ("I", 4)}
NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def load_glb(path):
    data = open(path, "rb").read()
    magic, _, length = struct.unpack_from("<4sII", data, 0)
    assert magic == b"glTF", path
    jlen, _ = struct.unpack_from("<II", data, 12)
    doc = json.loads(data[20 : 20 + jlen])
    off = 20 + jlen
    blen, _ = struct.unpack_from("<II", data, off)
    return doc, data[off + 8 : off + 8 + blen]


def accessor(doc, binary, i):
    a = doc["accessors"][i]
    v = doc["bufferViews"][a["bufferView"]]
    fmt, size = COMP[a["componentType"]]
    n = NCOMP[a["type"]]
    start = v.get("byteOffset", 0) + a.get("byteOffset", 0)
    stride = v.get("byteStride", size * n)
    out = np.zeros((a["count"], n))
    for k in range(a["count"]):
        out[k] = struct.unpack_from("<" + fmt * n, binary, start + k * stride)
    return out


def quat_to_mat(q):
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def rodrigues(aa):
    t = np.linalg.norm(aa)
    if t < 1e-12:
        return np.eye(3)
    k = aa / t
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


def main(glb, frames_path, seq_id, model_path):
    doc, binary = load_glb(glb)
    skin = doc["skins"][0]
    joints = skin["joints"]
    ibm = accessor(doc, binary, skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
    mesh_node = next(n for n in doc["nodes"] if "skin" in n)
    prim = doc["meshes"][mesh_node["mesh"]]["primitives"][0]
    pos = accessor(doc, binary, prim["attributes"]["POSITION"])
    jw = accessor(doc, binary, prim["attributes"]["JOINTS_0"]).astype(int)
    ww = accessor(doc, binary, prim["attributes"]["WEIGHTS_0"])
    local = {}
    for j, node in enumerate(doc["nodes"]):
        m = np.eye(4)
        m[:3, :3] = quat_to_mat(node.get("rotation", [0, 0, 0, 1]))
        m[:3, 3] = node.get("translation", [0, 0, 0])
        local[j] = m
    for ch in doc["animations"][0]["channels"]:
        s = doc["animations"][0]["samplers"][ch["sampler"]]
        out = accessor(doc, binary, s["output"])[0]
        node = ch["target"]["node"]
        if ch["target"]["path"] == "rotation":
            local[node][:3, :3] = quat_to_mat(out)
        elif ch["target"]["path"] == "translation":
            local[node][:3, 3] = out
    parent = {}
    for j, node in enumerate(doc["nodes"]):
        for c in node.get("children", []):
            parent[c] = j
    def world(j):
        return local[j] if j not in parent else world(parent[j]) @ local[j]
    mats = [world(j) @ ibm[k] for k, j in enumerate(joints)]
    hom = np.c_[pos, np.ones(len(pos))]
    skinned = np.zeros((len(pos), 3))
    for k in range(4):
        m = np.stack([mats[j] for j in jw[:, k]])
        skinned += ww[:, k : k + 1] * np.einsum("vab,vb->va", m, hom)[:, :3]
    # y up -> z up: the inverse of the export's -90 degrees about x.
    zup = np.c_[skinned[:, 0], -skinned[:, 2], skinned[:, 1]]

    f = pq.read_table(frames_path).to_pydict()
    i = next(k for k, s in enumerate(f["sequence_id"]) if s == seq_id and f["frame"][k] == 0)
    keys = ["global_orient", "body_pose", "jaw_pose", "leye_pose", "reye_pose", "left_hand_pose", "right_hand_pose"]
    pose = np.concatenate([np.asarray(f[k][i], dtype=np.float64) for k in keys]).reshape(-1, 3)
    model = np.load(model_path)
    sd = model["shapedirs"].astype(np.float64)
    ns = 300 if sd.shape[2] >= 400 else sd.shape[2] // 2
    b = np.zeros(ns)
    betas = np.asarray(f["betas"][i])
    b[: min(ns, betas.size)] = betas[:ns]
    v = model["v_template"] + sd[:, :, :ns] @ b
    J = model["J_regressor"] @ v
    par = model["kintree_table"][0].astype(np.int64)
    G = np.zeros((len(J), 4, 4))
    for j in range(len(J)):
        L = np.eye(4)
        L[:3, :3] = rodrigues(pose[j])
        L[:3, 3] = J[j] - (J[par[j]] if j > 0 else 0)
        G[j] = L if j == 0 else G[par[j]] @ L
    A = G.copy()
    A[:, :3, 3] -= np.einsum("jab,jb->ja", G[:, :3, :3], J)
    T = np.einsum("vj,jab->vab", model["weights"], A)
    ref = np.einsum("vab,vb->va", T[:, :3, :3], v) + T[:, :3, 3] + np.asarray(f["transl"][i])
    err = np.abs(zup - ref).max()
    print(f"{glb}: frame 0, {len(pos)} vertices, largest difference to SMPL-X LBS {err * 1000:.2f} mm")
    if err > 0.01:
        sys.exit(f"the GLB's skinned body differs from the SMPL-X parameters by {err:.3f} m")


if __name__ == "__main__":
    main(*sys.argv[1:5])
