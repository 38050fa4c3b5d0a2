#!/usr/bin/env python3
"""Builds a tiny denoiser for the infill stage's ONNX backend, with the `onnx` package only.

It has the contract of stages/infill/src/onnx.rs:
  inputs  x_t   float32 [1, T, D]   noisy motion at timestep t
          t     int64   [1]         timestep on the training schedule
          known float32 [1, T, D]   known frames' features, zeros elsewhere
          mask  float32 [1, T, 1]   1 on known frames
  output  x0    float32 [1, T, D]   prediction of the clean motion

It is not trained: its x0 is a local linear regression (Gaussian kernel over time, bandwidth
--bandwidth frames) of the known frames, which continues the known frames' trends into the
gap and bridges it smoothly, mixed with a light temporal smoothing of x_t whose share grows as
t falls (x_t is less noisy late in sampling):
  x0 = (1 - lam_t) x0_ll + lam_t (S x_t),   lam_t = lam * (1 - t / train_steps).
Per frame i, with weights w_ij m_j and offsets d = j - i: S_k = sum w m d^k, T_k = sum w m d^k y,
x0_ll = (S2 T0 - S1 T1 + eps T0 / S0) / (S0 S2 - S1^2 + eps). All sums are fixed T x T matrix
products, so T is fixed by --frames (the window).

usage: tiny_denoiser.py OUT.onnx [--frames T] [--features D] [--train-steps N]
       [--bandwidth FRAMES] [--lam L]
"""
import argparse

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper


def kernel(t, sigma, power=0, normalise=False):
    i = np.arange(t, dtype=np.float64)
    d = i[None, :] - i[:, None]
    w = np.exp(-(d ** 2) / (2.0 * sigma * sigma)) * d ** power
    if normalise:
        w /= w.sum(axis=1, keepdims=True)
    return w.astype(np.float32)


def build(frames, features, train_steps, bandwidth, lam):
    init = [
        numpy_helper.from_array(kernel(frames, bandwidth, 0), "w0"),
        numpy_helper.from_array(kernel(frames, bandwidth, 1), "w1"),
        numpy_helper.from_array(kernel(frames, bandwidth, 2), "w2"),
        numpy_helper.from_array(kernel(frames, 1.5, 0, normalise=True), "w_smooth"),
        numpy_helper.from_array(np.array(1e-6, dtype=np.float32), "eps"),
        numpy_helper.from_array(np.array(float(train_steps), dtype=np.float32), "train_steps"),
        numpy_helper.from_array(np.array(1.0, dtype=np.float32), "one"),
        numpy_helper.from_array(np.array(lam, dtype=np.float32), "lam"),
    ]
    n = helper.make_node
    nodes = [
        n("Mul", ["known", "mask"], ["y"]),
        n("MatMul", ["w0", "mask"], ["s0"]),
        n("MatMul", ["w1", "mask"], ["s1"]),
        n("MatMul", ["w2", "mask"], ["s2"]),
        n("MatMul", ["w0", "y"], ["t0"]),
        n("MatMul", ["w1", "y"], ["t1"]),
        n("Mul", ["s2", "t0"], ["s2t0"]),
        n("Mul", ["s1", "t1"], ["s1t1"]),
        n("Sub", ["s2t0", "s1t1"], ["num"]),
        n("Add", ["s0", "eps"], ["s0e"]),
        n("Div", ["t0", "s0e"], ["nw"]),
        n("Mul", ["nw", "eps"], ["nw_eps"]),
        n("Add", ["num", "nw_eps"], ["num_r"]),
        n("Mul", ["s0", "s2"], ["s0s2"]),
        n("Mul", ["s1", "s1"], ["s1s1"]),
        n("Sub", ["s0s2", "s1s1"], ["det"]),
        n("Add", ["det", "eps"], ["det_r"]),
        n("Div", ["num_r", "det_r"], ["ll"]),
        n("MatMul", ["w_smooth", "x_t"], ["sx"]),
        n("Cast", ["t"], ["t_f"], to=TensorProto.FLOAT),
        n("Div", ["t_f", "train_steps"], ["t_share"]),
        n("Sub", ["one", "t_share"], ["late"]),
        n("Mul", ["lam", "late"], ["lam_t"]),
        n("Sub", ["sx", "ll"], ["diff"]),
        n("Mul", ["diff", "lam_t"], ["mix"]),
        n("Add", ["ll", "mix"], ["x0"]),
    ]
    f32 = TensorProto.FLOAT
    graph = helper.make_graph(
        nodes,
        "tiny_denoiser",
        [
            helper.make_tensor_value_info("x_t", f32, [1, frames, features]),
            helper.make_tensor_value_info("t", TensorProto.INT64, [1]),
            helper.make_tensor_value_info("known", f32, [1, frames, features]),
            helper.make_tensor_value_info("mask", f32, [1, frames, 1]),
        ],
        [helper.make_tensor_value_info("x0", f32, [1, frames, features])],
        initializer=init,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="mogras tiny_denoiser")
    # IR version 8 (ONNX 1.10+) loads in every ONNX Runtime from 1.10 on.
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--frames", type=int, default=64, help="window T (default 64)")
    ap.add_argument("--features", type=int, default=333, help="features per frame D (default 333, the infill layout)")
    ap.add_argument("--train-steps", type=int, default=1000)
    ap.add_argument("--bandwidth", type=float, default=6.0, help="kernel width of the regression, frames (default 6)")
    ap.add_argument("--lam", type=float, default=0.1, help="share of the smoothed x_t at t = 0")
    a = ap.parse_args()
    if a.frames < 1 or a.features < 1 or a.train_steps < 1 or a.bandwidth <= 0:
        ap.error("frames, features, train-steps and bandwidth must be positive")
    onnx.save(build(a.frames, a.features, a.train_steps, a.bandwidth, a.lam), a.out)


if __name__ == "__main__":
    main()
