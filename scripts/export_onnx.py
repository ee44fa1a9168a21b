#!/usr/bin/env python3
"""Exports afford2act's nets to ONNX from their safetensors weights.

--checkpoint STEM: a trained keypoint policy (<stem>.safetensors + <stem>.json) to <stem>.onnx
(or --out), for `eval --policy-runtime onnx` and `deploy --policy-runtime onnx`.
--perception DIR: the learned affordance and descriptor nets (DIR/affordance.safetensors,
DIR/descriptors.safetensors) to DIR/affordance.onnx and DIR/descriptors.onnx, for
`--perception onnx` (the contract README states: affordance rgb [1,3,H,W] in [0,1] + text
[1,384] -> heatmap [1,1,H,W] in [0,1]; features rgb [1,3,H,W] -> features [1,16,H,W]).

The graph is the policy's forward pass written out op by op from the checkpoint's weights
(the same one `policy::native` computes): token embedding + index embedding, `layers` pre-norm
transformer blocks (multi-head attention, ReLU MLP), a final LayerNorm, the softmax gate over
the tokens (uniform 1/N weights for a no-gating checkpoint), the gate-weighted pool joined to
the global features, a two-layer ReLU MLP and the delta and gripper heads.

  inputs:  tokens [B, N, F] float32 (normalised token features), global [B, G] float32 (the gripper command, then the
           standardised TCP pose of a `proprio` checkpoint: G = 1 or 10)
  outputs: delta [B, 6 chunk] (normalised), grip [B, chunk] (logit), gate [B, N]
  (an ensemble checkpoint, `policy.members` > 1: every member in one graph, the members' mean
  delta and gate, and the logit of their mean closing probability)

Needs `onnx` (scripts/setup.sh installs it). Usage:
  python3 scripts/export_onnx.py --checkpoint results/quick/models/lift_gated [--out F.onnx]
"""
import argparse
import json
import struct
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17  # LayerNormalization


def read_safetensors(path):
    """name -> float32 array (the format: u64 header length, JSON header, raw little-endian data)."""
    with open(path, "rb") as f:
        blob = f.read()
    if len(blob) < 8:
        sys.exit(f"{path}: not a safetensors file (too short)")
    n = struct.unpack("<Q", blob[:8])[0]
    try:
        header = json.loads(blob[8 : 8 + n])
    except ValueError as e:
        sys.exit(f"{path}: corrupt safetensors header: {e}")
    data = blob[8 + n :]
    out = {}
    for name, t in header.items():
        if name == "__metadata__":
            continue
        if t["dtype"] != "F32":
            sys.exit(f"{path}: tensor {name} is {t['dtype']}, expected F32")
        a, b = t["data_offsets"]
        out[name] = np.frombuffer(data[a:b], dtype="<f4").reshape(t["shape"]).astype(np.float32)
    return out


class Graph:
    def __init__(self, weights):
        self.w = weights
        self.nodes, self.inits, self.n = [], [], 0

    def const(self, name, array):
        self.inits.append(numpy_helper.from_array(np.asarray(array), name))
        return name

    def weight(self, name, transpose=False):
        """An initializer of weight `name` ([out, in] in the checkpoint; transposed for MatMul)."""
        a = self.w[name]
        return self.const(name + (".T" if transpose else ""), a.T.copy() if transpose else a)

    def op(self, kind, inputs, **attrs):
        self.n += 1
        out = f"{kind.lower()}_{self.n}"
        self.nodes.append(helper.make_node(kind, inputs, [out], **attrs))
        return out

    def linear(self, x, name):
        return self.op("Add", [self.op("MatMul", [x, self.weight(name + ".w", True)]), self.weight(name + ".b")])

    def layer_norm(self, x, name):
        return self.op("LayerNormalization", [x, self.weight(name + ".g"), self.weight(name + ".b")], axis=-1, epsilon=1e-5)


def member(g, cfg, p):
    """One network's forward pass on the graph's inputs, its weights under the prefix `p`
    (empty for a single network; `m{i}.` for ensemble member i >= 1): (delta, grip, gate)."""
    d, heads, layers = cfg["d_model"], cfg["heads"], cfg["layers"]
    dh = d // heads
    z = g.op("Add", [g.linear("tokens", p + "embed"), g.weight(p + "index")])
    qkv_shape = g.const(p + "qkv_shape", np.array([0, 0, 3, heads, dh], dtype=np.int64))
    merged = g.const(p + "merged_shape", np.array([0, 0, d], dtype=np.int64))
    scale = g.const(p + "scale", np.array(np.sqrt(dh), dtype=np.float32))
    for l in range(layers):
        q_ = f"{p}l{l}"
        x1 = g.layer_norm(z, f"{q_}.ln1")
        qkv = g.op("Reshape", [g.linear(x1, f"{q_}.qkv"), qkv_shape])  # [B, N, 3, H, dh]
        qkv = g.op("Transpose", [qkv], perm=[2, 0, 3, 1, 4])  # [3, B, H, N, dh]
        q, k, v = (g.op("Gather", [qkv, g.const(f"{q_}.pick{i}", np.array(i, dtype=np.int64))], axis=0) for i in range(3))
        s = g.op("Div", [g.op("MatMul", [q, g.op("Transpose", [k], perm=[0, 1, 3, 2])]), scale])
        y = g.op("MatMul", [g.op("Softmax", [s], axis=-1), v])  # [B, H, N, dh]
        y = g.op("Reshape", [g.op("Transpose", [y], perm=[0, 2, 1, 3]), merged])
        z = g.op("Add", [z, g.linear(y, f"{q_}.out")])
        h = g.op("Relu", [g.linear(g.layer_norm(z, f"{q_}.ln2"), f"{q_}.ff1")])
        z = g.op("Add", [z, g.linear(h, f"{q_}.ff2")])
    zf = g.layer_norm(z, p + "lnf")
    axis2 = g.const(p + "axis2", np.array([2], dtype=np.int64))
    if cfg["gating"]:
        scores = g.op("Squeeze", [g.linear(zf, p + "gate"), axis2])  # [B, N]
    else:
        # Softmax of zeros is exactly 1/N, as the native engine's uniform weights.
        scores = g.op("ReduceSum", [g.op("Mul", [zf, g.const(p + "zero", np.array(0.0, dtype=np.float32))]), g.const(p + "axis_last", np.array([-1], dtype=np.int64))], keepdims=0)
    gate = g.op("Softmax", [scores], axis=-1)
    pooled = g.op("Squeeze", [g.op("MatMul", [g.op("Unsqueeze", [gate, g.const(p + "axis1", np.array([1], dtype=np.int64))]), zf]), g.const(p + "axis1b", np.array([1], dtype=np.int64))])
    hin = g.op("Concat", [pooled, "global"], axis=-1)
    m1 = g.op("Relu", [g.linear(hin, p + "mlp1")])
    m2 = g.op("Relu", [g.linear(m1, p + "mlp2")])
    return g.linear(m2, p + "delta"), g.linear(m2, p + "grip"), gate


def build(cfg, weights):
    n = cfg["k_object"] + cfg["n_ee"]
    d = cfg["d_model"]
    f = weights["embed.w"].shape[1]
    members = cfg.get("members", 1)
    g = Graph(weights)
    nets = [member(g, cfg, f"m{i}." if i else "") for i in range(members)]
    if members == 1:
        delta, grip, gate = nets[0]
    else:
        # An ensemble (PolicyConfig::members): the agent acts on the members' mean delta,
        # mean closing probability and mean gate; the output keeps the contract's logit, the
        # logit of the mean probability.
        delta = g.op("Mean", [m[0] for m in nets])
        gate = g.op("Mean", [m[2] for m in nets])
        prob = g.op("Mean", [g.op("Sigmoid", [m[1]]) for m in nets])
        one = g.const("one", np.array(1.0, dtype=np.float32))
        grip = g.op("Sub", [g.op("Log", [prob]), g.op("Log", [g.op("Sub", [one, prob])])])
    outs = {"delta": delta, "grip": grip, "gate": gate}
    for name, src in outs.items():
        g.nodes.append(helper.make_node("Identity", [src], [name]))
    inputs = [helper.make_tensor_value_info("tokens", TensorProto.FLOAT, ["batch", n, f]), helper.make_tensor_value_info("global", TensorProto.FLOAT, ["batch", weights["mlp1.w"].shape[1] - d])]
    outputs = [
        # A policy with an action chunk predicts `chunk` steps: the heads' widths say how many.
        helper.make_tensor_value_info("delta", TensorProto.FLOAT, ["batch", weights["delta.w"].shape[0]]),
        helper.make_tensor_value_info("grip", TensorProto.FLOAT, ["batch", weights["grip.w"].shape[0]]),
        helper.make_tensor_value_info("gate", TensorProto.FLOAT, ["batch", n]),
    ]
    graph = helper.make_graph(g.nodes, "afford2act_policy", inputs, outputs, g.inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="afford2act scripts/export_onnx.py")
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


# The U-Net both learned perception nets share (src/keypoints/learned/mod.rs): channels at
# 1, 1/2, 1/4, 1/8 resolution, FiLM by the text embedding after every encoder stage.
CH = [12, 20, 32, 48]


def unet(g, x, text):
    def conv(name, x, stride=1, dilation=1):
        k = g.w[name + ".w"].shape[3]
        p = dilation * (k // 2)
        return g.op("Conv", [x, g.weight(name + ".w"), g.weight(name + ".b")], pads=[p, p, p, p], strides=[stride, stride], dilations=[dilation, dilation])

    def relu(x):
        return g.op("Relu", [x])

    def film(x, stage):
        if text is None:
            return x
        c = CH[stage]
        gb = g.op("Gemm", [text, g.weight(f"f{stage}.w"), g.weight(f"f{stage}.b")], transB=1)  # [B, 2c]
        shape = g.const(f"film{stage}_shape", np.array([0, c, 1, 1], dtype=np.int64))
        scale = g.op("Reshape", [g.op("Slice", [gb, g.const(f"s{stage}a", np.array([0], dtype=np.int64)), g.const(f"s{stage}b", np.array([c], dtype=np.int64)), g.const(f"s{stage}ax", np.array([1], dtype=np.int64))]), shape])
        shift = g.op("Reshape", [g.op("Slice", [gb, g.const(f"s{stage}c", np.array([c], dtype=np.int64)), g.const(f"s{stage}d", np.array([2 * c], dtype=np.int64)), g.const(f"s{stage}ax2", np.array([1], dtype=np.int64))]), shape])
        one = g.const(f"one{stage}", np.array(1.0, dtype=np.float32))
        return g.op("Add", [g.op("Mul", [x, g.op("Add", [scale, one])]), shift])

    scales = g.const("up2", np.array([1, 1, 2, 2], dtype=np.float32))

    def up(x, skip):
        # Nearest, index floor(i / 2): candle's upsample_nearest2d at exactly twice the size.
        r = g.op("Resize", [x, "", scales], mode="nearest", coordinate_transformation_mode="asymmetric", nearest_mode="floor")
        return g.op("Concat", [r, skip], axis=1)

    e0 = film(relu(conv("e0", x)), 0)
    e1 = film(relu(conv("e1b", relu(conv("e1a", e0, 2)))), 1)
    e2 = film(relu(conv("e2b", relu(conv("e2a", e1, 2)))), 2)
    e3 = relu(conv("e3a", e2, 2))
    e3 = g.op("Add", [relu(conv("e3b", e3, 1, 2)), e3])
    e3 = g.op("Add", [relu(conv("e3c", e3, 1, 4)), e3])
    e3 = film(e3, 3)
    d2 = relu(conv("d2", up(e3, e2)))
    d1 = relu(conv("d1", up(d2, e1)))
    d0 = relu(conv("d0", up(d1, e0)))
    return conv("head", d0)


def perception(weights, prompt):
    """The affordance (prompt) or descriptor graph: rgb in [0, 1], standardised as the pipeline
    does ((v - 0.5) / 0.25), through the U-Net; the affordance map through a sigmoid."""
    g = Graph(weights)
    x = g.op("Div", [g.op("Sub", ["rgb", g.const("half", np.array(0.5, dtype=np.float32))]), g.const("quarter", np.array(0.25, dtype=np.float32))])
    y = unet(g, x, "text" if prompt else None)
    inputs = [helper.make_tensor_value_info("rgb", TensorProto.FLOAT, [1, 3, "height", "width"])]
    if prompt:
        y = g.op("Sigmoid", [y])
        inputs.append(helper.make_tensor_value_info("text", TensorProto.FLOAT, [1, 384]))
        name, channels = "heatmap", 1
    else:
        name, channels = "features", weights["head.w"].shape[0]
    g.nodes.append(helper.make_node("Identity", [y], [name]))
    outputs = [helper.make_tensor_value_info(name, TensorProto.FLOAT, [1, channels, "height", "width"])]
    graph = helper.make_graph(g.nodes, "afford2act_" + ("affordance" if prompt else "descriptors"), inputs, outputs, g.inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="afford2act scripts/export_onnx.py")
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", help="checkpoint stem (…/lift_gated for lift_gated.{safetensors,json})")
    ap.add_argument("--perception", help="folder of affordance.safetensors and descriptors.safetensors (e.g. models)")
    ap.add_argument("--out", help="output file (default <stem>.onnx; --checkpoint only)")
    a = ap.parse_args()
    if a.perception:
        for name, prompt in [("affordance", True), ("descriptors", False)]:
            src = f"{a.perception}/{name}.safetensors"
            model = perception(read_safetensors(src), prompt)
            out = f"{a.perception}/{name}.onnx"
            onnx.save(model, out)
            print(f"wrote {out} ({len(model.graph.node)} nodes, opset {OPSET})")
        return
    if not a.checkpoint:
        ap.error("give --checkpoint STEM or --perception DIR")
    stem = a.checkpoint[: -len(".safetensors")] if a.checkpoint.endswith(".safetensors") else a.checkpoint
    try:
        meta = json.load(open(stem + ".json"))
    except (OSError, ValueError) as e:
        sys.exit(f"{stem}.json: {e}")
    cfg = meta["policy"]
    model = build(cfg, read_safetensors(stem + ".safetensors"))
    out = a.out or stem + ".onnx"
    onnx.save(model, out)
    print(f"wrote {out} ({len(model.graph.node)} nodes, opset {OPSET})")


if __name__ == "__main__":
    main()
