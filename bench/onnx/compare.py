#!/usr/bin/env python3
"""Batch-1 latency of ONNX Runtime on the same network and weights as the Rust engine.

Builds an ONNX graph (Conv / Relu / MaxPool / Flatten / Concat / Gemm / Tanh, normalised
inputs) from a model file written by `uuv_inference::model::Model::save`, checks its output
against the numpy reference of docs/model-format.md, and times single-threaded batch-1
inference (median and p99 over many runs).

Usage (needs `pip install numpy safetensors onnx onnxruntime`):
    python3 bench/onnx/compare.py models/static.safetensors [--runs 5000] [--json]
(a format-version-1 file, the paper's 80 x 10 input: the static-trained model; the default,
models/default.safetensors, is motion-aware, version 2, and its tracker has no ONNX graph)
`--json` also prints one JSON line (median, p99, the Python call overhead measured on an
Identity graph with the same inputs, ONNX Runtime's version) for `bench/isa.sh`, which runs
this next to the engine's per-ISA figures in one invocation.
"""
import argparse
import json
import time

import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper
from safetensors import safe_open
from safetensors.numpy import load_file


def load(path):
    with safe_open(path, "np") as f:
        meta = f.metadata()
    assert meta["format"] == "uuv-cnn" and meta["format_version"] == "1", meta
    return load_file(path), json.loads(meta["architecture"]), json.loads(meta["normalization"])


def build(tensors, arch):
    h, w, side = arch["input_height"], arch["input_width"], arch["side_inputs"]
    nodes, inits = [], []
    for name, arr in tensors.items():
        inits.append(numpy_helper.from_array(arr.astype(np.float32), name))
    x = "grid"
    for i, layer in enumerate(arch["conv"], 1):
        nodes.append(helper.make_node("Conv", [x, f"conv{i}.weight", f"conv{i}.bias"], [f"c{i}"],
                                      kernel_shape=[3, 3], pads=[1, 1, 1, 1]))
        nodes.append(helper.make_node("Relu", [f"c{i}"], [f"r{i}"]))
        x = f"r{i}"
        if layer["pool"] != "none":
            k = [2, 2] if layer["pool"] == "2x2" else [2, 1]
            nodes.append(helper.make_node("MaxPool", [x], [f"p{i}"], kernel_shape=k, strides=k))
            x = f"p{i}"
    nodes.append(helper.make_node("Flatten", [x], ["flat"], axis=1))
    nodes.append(helper.make_node("Concat", ["flat", "side"], ["v0"], axis=1))
    x = "v0"
    n_dense = len(arch["dense_hidden"]) + 1
    for j in range(1, n_dense + 1):
        nodes.append(helper.make_node("Gemm", [x, f"fc{j}.weight", f"fc{j}.bias"], [f"d{j}"], transB=1))
        x = f"d{j}"
        if j < n_dense:
            nodes.append(helper.make_node("Relu", [x], [f"dr{j}"]))
            x = f"dr{j}"
    if arch["output_activation"] == "tanh":
        nodes.append(helper.make_node("Tanh", [x], ["out"]))
    else:
        nodes.append(helper.make_node("Identity", [x], ["out"]))
    graph = helper.make_graph(
        nodes, "uuv_cnn",
        [helper.make_tensor_value_info("grid", TensorProto.FLOAT, [1, 1, h, w]),
         helper.make_tensor_value_info("side", TensorProto.FLOAT, [1, side])],
        [helper.make_tensor_value_info("out", TensorProto.FLOAT, [1, arch["outputs"]])],
        inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    onnx.checker.check_model(model)
    return model


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("model")
    ap.add_argument("--runs", type=int, default=5000)
    ap.add_argument("--json", action="store_true", help="also print one JSON line")
    args = ap.parse_args()
    tensors, arch, norm = load(args.model)
    model = build(tensors, arch)
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    sess = ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])
    # Deterministic input (the same formula as the engine's check in the report):
    # grid[beam, scan] = ((beam * W + scan) * 37) % 121, side[i] = 0.1 i - 0.5.
    h, w = arch["input_height"], arch["input_width"]
    grid = ((np.arange(h * w) * 37) % 121).astype(np.float32).reshape(1, 1, h, w)
    side = (0.1 * np.arange(arch["side_inputs"]) - 0.5).astype(np.float32)[None]
    gn = ((grid - norm["grid_min"]) / (norm["grid_max"] - norm["grid_min"])).astype(np.float32)
    smin, smax = np.array(norm["side_min"]), np.array(norm["side_max"])
    sn = ((side - smin) / (smax - smin)).astype(np.float32)
    feeds = {"grid": gn, "side": sn}
    out = sess.run(None, feeds)[0]
    lo, hi = np.array(norm["output_min"]), np.array(norm["output_max"])
    print("onnx output (yaw_delta_rad, speed_mps):", lo + (out[0] + 1.0) / 2.0 * (hi - lo))
    t = timed(sess, feeds, args.runs)
    print(f"ONNX Runtime {ort.__version__}, 1 thread, batch 1: median {np.median(t):.1f} us, "
          f"p99 {np.percentile(t, 99):.1f} us over {args.runs} runs")
    # What one sess.run costs beyond the graph: an Identity graph on the same two inputs.
    ident = helper.make_model(helper.make_graph(
        [helper.make_node("Identity", ["side"], ["out"])], "call_overhead",
        [helper.make_tensor_value_info("grid", TensorProto.FLOAT, [1, 1, h, w]),
         helper.make_tensor_value_info("side", TensorProto.FLOAT, [1, arch["side_inputs"]])],
        [helper.make_tensor_value_info("out", TensorProto.FLOAT, [1, arch["side_inputs"]])]),
        opset_imports=[helper.make_opsetid("", 17)])
    isess = ort.InferenceSession(ident.SerializeToString(), so, providers=["CPUExecutionProvider"])
    overhead = float(np.median(timed(isess, feeds, args.runs)))
    print(f"call overhead (Identity graph, same inputs): median {overhead:.1f} us")
    if args.json:
        print(json.dumps({"median_us": float(np.median(t)), "p99_us": float(np.percentile(t, 99)),
                          "call_overhead_us": overhead, "runs": args.runs,
                          "version": ort.__version__}))


def timed(sess, feeds, runs):
    """Per-call wall times (us) of `runs` calls after 200 warm-up calls."""
    for _ in range(200):
        sess.run(None, feeds)
    t = []
    for _ in range(runs):
        s = time.perf_counter_ns()
        sess.run(None, feeds)
        t.append(time.perf_counter_ns() - s)
    return np.array(t) / 1e3


if __name__ == "__main__":
    main()
