#!/usr/bin/env python3
"""Builds a tiny grasp model for the grasp stage's ONNX backend, with the `onnx` package only.

It has the contract of stages/grasp/src/onnx.rs:
  input   points    float32 [1, N, 3]     object surface points, centred object frame
  outputs wrist     float32 [1, K, 4, 4]  wrist joint transforms in that frame
          hand_pose float32 [1, K, 45]    the hand's 15 joints, axis-angle

It is not trained. Each of the K proposals of SPEC.json is a hand placement relative to an
extreme of the points: `{"anchor": [a_x, a_y, a_z], "offset": [3], "rotation": [9, row-major],
"hand_pose": [45]}` with each a_i in {"min", "mean", "max"}; the wrist translation is
(anchor_x(points_x), anchor_y(points_y), anchor_z(points_z)) + offset, the rotation and the
hand pose are constants. So the proposals follow the object's extent, as a model's would.

usage: tiny_grasp.py OUT.onnx SPEC.json [--points N]
"""
import argparse
import json

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper


def build(spec, points):
    k = len(spec)
    nodes, init = [], []

    def const(name, array):
        init.append(numpy_helper.from_array(np.asarray(array, dtype=np.float32), name))
        return name

    init.append(numpy_helper.from_array(np.array([1], dtype=np.int64), "axis1"))
    for op in ["Min", "Mean", "Max"]:
        nodes.append(helper.make_node(f"Reduce{op}", ["points", "axis1"], [op.lower()], keepdims=0))
    # translation[k] = sum over {min, mean, max} of select * value + offset, as [1, K, 3].
    sel = {a: np.zeros((k, 3), dtype=np.float32) for a in ["min", "mean", "max"]}
    for i, p in enumerate(spec):
        for c, a in enumerate(p["anchor"]):
            sel[a][i, c] = 1.0
    terms = []
    for a in ["min", "mean", "max"]:
        nodes.append(helper.make_node("Unsqueeze", [a, "axis1"], [f"{a}_u"]))  # [1, 1, 3]
        nodes.append(helper.make_node("Mul", [f"{a}_u", const(f"sel_{a}", sel[a][None])], [f"{a}_t"]))
        terms.append(f"{a}_t")
    nodes.append(helper.make_node("Sum", terms + [const("offset", np.array([p["offset"] for p in spec])[None])], ["translation"]))
    # Into the 4x4: translation (x, y, z) to flat entries 3, 7, 11, plus the constant rest.
    place = np.zeros((3, 16), dtype=np.float32)
    for c in range(3):
        place[c, 4 * c + 3] = 1.0
    rest = np.zeros((1, k, 16), dtype=np.float32)
    for i, p in enumerate(spec):
        r = np.asarray(p["rotation"], dtype=np.float32).reshape(3, 3)
        m = np.eye(4, dtype=np.float32)
        m[:3, :3] = r
        rest[0, i] = m.reshape(16)
    nodes.append(helper.make_node("MatMul", ["translation", const("place", place)], ["t16"]))
    nodes.append(helper.make_node("Add", ["t16", const("rest", rest)], ["flat"]))
    init.append(numpy_helper.from_array(np.array([1, k, 4, 4], dtype=np.int64), "shape44"))
    nodes.append(helper.make_node("Reshape", ["flat", "shape44"], ["wrist"]))
    nodes.append(helper.make_node("Identity", [const("hand", np.array([p["hand_pose"] for p in spec])[None])], ["hand_pose"]))
    graph = helper.make_graph(
        nodes,
        "tiny_grasp",
        [helper.make_tensor_value_info("points", TensorProto.FLOAT, [1, points, 3])],
        [helper.make_tensor_value_info("wrist", TensorProto.FLOAT, [1, k, 4, 4]), helper.make_tensor_value_info("hand_pose", TensorProto.FLOAT, [1, k, 45])],
        init,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)], producer_name="mogras tiny_grasp")
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out")
    ap.add_argument("spec")
    ap.add_argument("--points", type=int, default=256)
    a = ap.parse_args()
    spec = json.load(open(a.spec))
    for p in spec:
        assert len(p["anchor"]) == 3 and all(x in ("min", "mean", "max") for x in p["anchor"]), p["anchor"]
        assert len(p["offset"]) == 3 and len(p["rotation"]) == 9 and len(p["hand_pose"]) == 45, "offset [3], rotation [9], hand_pose [45]"
    onnx.save(build(spec, a.points), a.out)
    print(f"wrote {a.out}: {len(spec)} proposals, {a.points} points")


if __name__ == "__main__":
    main()
