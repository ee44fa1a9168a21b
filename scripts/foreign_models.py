#!/usr/bin/env python3
"""Small "foreign" ONNX models for the contract test (tests/onnx_perception.rs): shaped like
a researcher's exported affordance or feature model, with another stride and channel count
than ours, and a few that break the contract.

  python3 scripts/foreign_models.py KIND OUT.onnx
  KIND: features_stride4_c8 | affordance_stride2 | features_rank3 | affordance_no_text | features_grey
"""
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper


def model(nodes, inputs, outputs, inits):
    g = helper.make_graph(nodes, "foreign", inputs, outputs, [numpy_helper.from_array(v, k) for k, v in inits.items()])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)], producer_name="afford2act foreign_models.py")
    m.ir_version = 8
    onnx.checker.check_model(m)
    return m


def rgb(channels=3):
    return helper.make_tensor_value_info("rgb", TensorProto.FLOAT, [1, channels, "h", "w"])


def out(name, shape):
    return helper.make_tensor_value_info(name, TensorProto.FLOAT, shape)


def main():
    kind, path = sys.argv[1], sys.argv[2]
    rng = np.random.default_rng(0)
    if kind in ("features_stride4_c8", "features_rank3", "features_grey"):
        cin = 1 if kind == "features_grey" else 3
        w = rng.normal(size=(8, cin, 4, 4)).astype(np.float32)
        nodes = [helper.make_node("Conv", ["rgb", "w"], ["features" if kind != "features_rank3" else "f4"], strides=[4, 4])]
        shape = [1, 8, "h4", "w4"]
        if kind == "features_rank3":
            nodes.append(helper.make_node("Squeeze", ["f4", "axis0"], ["features"]))
            shape = [8, "h4", "w4"]
        inits = {"w": w} if kind != "features_rank3" else {"w": w, "axis0": np.array([0], dtype=np.int64)}
        m = model(nodes, [rgb(cin)], [out("features", shape)], inits)
    elif kind in ("affordance_stride2", "affordance_no_text"):
        # A heatmap from colour at half resolution, shifted by the prompt embedding's mean.
        w = np.full((1, 3, 2, 2), 0.25, dtype=np.float32)
        nodes = [helper.make_node("Conv", ["rgb", "w"], ["c"], strides=[2, 2])]
        inputs = [rgb()]
        if kind == "affordance_stride2":
            nodes += [helper.make_node("ReduceMean", ["text"], ["t"], axes=[1], keepdims=1), helper.make_node("Reshape", ["t", "shape"], ["t4"]), helper.make_node("Add", ["c", "t4"], ["s"])]
            inputs.append(helper.make_tensor_value_info("text", TensorProto.FLOAT, [1, 384]))
            inits = {"w": w, "shape": np.array([1, 1, 1, 1], dtype=np.int64)}
        else:
            nodes.append(helper.make_node("Identity", ["c"], ["s"]))
            inits = {"w": w}
        nodes.append(helper.make_node("Sigmoid", ["s"], ["heatmap"]))
        m = model(nodes, inputs, [out("heatmap", [1, 1, "h2", "w2"])], inits)
    else:
        sys.exit(f"unknown kind {kind}")
    onnx.save(m, path)


if __name__ == "__main__":
    main()
