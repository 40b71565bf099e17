#!/usr/bin/env python3
"""ONNX Runtime anchor for `cargo bench -p infer`: batch-1 240x240 ResNet-18 latency of a
single stream (3 channels) and of late fusion (an RGB and a depth backbone plus one head),
built with onnx.helper from random weights, batch norm folded (as ORT's optimiser would).

Not part of pih: a measuring stick only (`pip install onnxruntime onnx numpy`).
Prints `ort | <case> | frames/s | p50 ms | p99 ms` rows in the bench's table format.
"""
import sys
import time

import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper

rng = np.random.default_rng(0)
nodes, inits = [], []
counter = [0]


def name(prefix):
    counter[0] += 1
    return f"{prefix}{counter[0]}"


def conv(x, cin, cout, k, s, p, relu=True, residual=None):
    w = numpy_helper.from_array(
        (rng.standard_normal((cout, cin, k, k)) * np.sqrt(2.0 / (cin * k * k))).astype(np.float32),
        name("w"))
    b = numpy_helper.from_array(np.zeros(cout, np.float32), name("b"))
    inits.extend([w, b])
    y = name("conv")
    nodes.append(helper.make_node("Conv", [x, w.name, b.name], [y], kernel_shape=[k, k],
                                  strides=[s, s], pads=[p, p, p, p]))
    if residual is not None:
        z = name("add")
        nodes.append(helper.make_node("Add", [y, residual], [z]))
        y = z
    if relu:
        z = name("relu")
        nodes.append(helper.make_node("Relu", [y], [z]))
        y = z
    return y


def backbone(x, cin):
    x = conv(x, cin, 64, 7, 2, 3)
    y = name("pool")
    nodes.append(helper.make_node("MaxPool", [x], [y], kernel_shape=[3, 3], strides=[2, 2],
                                  pads=[1, 1, 1, 1]))
    x, c = y, 64
    for width, stride in [(64, 1), (128, 2), (256, 2), (512, 2)]:
        for block in range(2):
            s = stride if block == 0 else 1
            identity = x if (s == 1 and c == width) else conv(x, c, width, 1, s, 0, relu=False)
            h = conv(x, c, width, 3, s, 1)
            x = conv(h, width, width, 3, 1, 1, residual=identity)
            c = width
    y = name("gap")
    nodes.append(helper.make_node("GlobalAveragePool", [x], [y]))
    z = name("flat")
    nodes.append(helper.make_node("Flatten", [y], [z]))
    return z


def model(late):
    nodes.clear()
    inits.clear()
    inputs = [helper.make_tensor_value_info("rgb", TensorProto.FLOAT, [1, 3, 240, 240])]
    f = backbone("rgb", 3)
    features = 512
    if late:
        inputs.append(helper.make_tensor_value_info("depth", TensorProto.FLOAT, [1, 1, 240, 240]))
        d = backbone("depth", 1)
        cat = name("cat")
        nodes.append(helper.make_node("Concat", [f, d], [cat], axis=1))
        f, features = cat, 1024
    w = numpy_helper.from_array(rng.standard_normal((features, 32)).astype(np.float32) * 0.01, "fc_w")
    inits.append(w)
    nodes.append(helper.make_node("MatMul", [f, "fc_w"], ["out"]))
    graph = helper.make_graph(nodes, "resnet18", inputs,
                              [helper.make_tensor_value_info("out", TensorProto.FLOAT, [1, 32])],
                              inits)
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])


def main():
    frames = int(sys.argv[1]) if len(sys.argv) > 1 else 40
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 2
    for case, late in [("rgb", False), ("late", True)]:
        sess = ort.InferenceSession(model(late).SerializeToString(), opts,
                                    providers=["CPUExecutionProvider"])
        feed = {"rgb": rng.standard_normal((1, 3, 240, 240)).astype(np.float32)}
        if late:
            feed["depth"] = rng.standard_normal((1, 1, 240, 240)).astype(np.float32)
        for _ in range(3):
            sess.run(None, feed)
        ms = []
        start = time.perf_counter()
        for _ in range(frames):
            t = time.perf_counter()
            sess.run(None, feed)
            ms.append((time.perf_counter() - t) * 1e3)
        fps = frames / (time.perf_counter() - start)
        ms.sort()
        p = lambda q: ms[round((len(ms) - 1) * q)]
        print(f"{case} | onnxruntime {ort.__version__} (network only) | {frames} | {fps:.1f} | "
              f"{p(0.5):.1f} | {p(0.99):.1f}")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
