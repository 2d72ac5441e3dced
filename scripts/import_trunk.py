"""Converts the Objectron sneakers network's layers up to stride 32 into tack's trunk weights.

Run by scripts/import-trunk (which installs the pinned tools and unpacks the npm package), not by
the build or the tests. It reads the ONNX graph that tflite2onnx made of
`object_detection_3d_sneakers.tflite`, checks that every layer is the one `src/model/objectron.rs`
builds (shapes, strides, padding, groups, ReLU6 and residual additions, in order), and writes:

- `weights/objectron-trunk.safetensors`: the 45 convolutions' weights and biases in f16, named
  as the Burn module's parameters (a trunk to stride 16 reads the first 33). The TFLite file stores f16; the script checks that f16 holds
  every value exactly, so nothing is rounded.
- `tests/fixtures/objectron/input.png` and `reference.safetensors`: a small seeded image and
  onnxruntime's stride-4, -8, -16 and -32 feature maps of it, which the Rust test compares with
  the Burn trunk's. The image is 80×96, so the stride-32 block sees an odd side (5 rows), which
  tack pads as TensorFlow's SAME does; the reference graph gets `auto_pad = SAME_UPPER` (the
  same rule) in place of the fixed 224×224 pads tflite2onnx wrote.

    python3 import_trunk.py SNEAKERS.onnx REPO_ROOT
"""

import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime
from onnx import helper, numpy_helper
from PIL import Image
from safetensors.numpy import save_file

# The inverted residual blocks of MobileNetV2 as this network has them, up to stride 32:
# (input channels, expansion channels or None, depthwise kernel, stride, output channels).
# A block adds its input to its output when the stride is 1 and the channels match.
BLOCKS = [
    (24, None, 3, 1, 16),
    (16, 64, 3, 2, 24),
    (24, 144, 3, 1, 24),  # stride 4 features: `add`
    (24, 144, 5, 2, 40),
    (40, 240, 5, 1, 40),  # stride 8: `add_1`
    (40, 240, 3, 2, 80),
    (80, 480, 3, 1, 80),
    (80, 480, 3, 1, 80),
    (80, 480, 5, 1, 112),
    (112, 672, 5, 1, 112),
    (112, 672, 5, 1, 112),  # stride 16: `add_5`
    (112, 672, 5, 2, 192),
    (192, 1152, 5, 1, 192),
    (192, 1152, 5, 1, 192),
    (192, 1152, 5, 1, 192),  # stride 32: `add_8`
]
FEATURES = {
    "stride4": "model/tf.__operators__.add/AddV2",
    "stride8": "model/tf.__operators__.add_1/AddV2",
    "stride16": "model/tf.__operators__.add_5/AddV2",
    "stride32": "model/tf.__operators__.add_8/AddV2",
}


def same_pads(kernel, stride):
    """TensorFlow's SAME padding [top, left, bottom, right] for an even input size."""
    if stride == 1:
        p = kernel // 2
        return [p, p, p, p]
    total = kernel - 2
    return [total // 2, total // 2, total - total // 2, total - total // 2]


def expected_layers():
    """(parameter name, weight shape, stride, pads, groups, relu6) of every convolution."""
    layers = [("stem", (24, 3, 3, 3), 2, same_pads(3, 2), 1, True)]
    for i, (c_in, expand, k, s, c_out) in enumerate(BLOCKS):
        hidden = expand or c_in
        if expand:
            layers.append((f"blocks.{i}.expand", (hidden, c_in, 1, 1), 1, [0] * 4, 1, True))
        layers.append((f"blocks.{i}.depthwise", (hidden, 1, k, k), s, same_pads(k, s), hidden, True))
        layers.append((f"blocks.{i}.project", (c_out, hidden, 1, 1), 1, [0] * 4, 1, False))
    return layers


def main(onnx_path, root):
    model = onnx.load(onnx_path)
    graph = model.graph
    inits = {t.name: numpy_helper.to_array(t) for t in graph.initializer}
    consumers = {}
    for node in graph.node:
        for name in node.input:
            consumers.setdefault(name, []).append(node)

    convs = [n for n in graph.node if n.op_type == "Conv"]
    tensors = {}
    for node, (name, shape, stride, pads, groups, relu6) in zip(convs, expected_layers()):
        attrs = {a.name: helper.get_attribute_value(a) for a in node.attribute}
        weight, bias = inits[node.input[1]], inits[node.input[2]]
        found = (weight.shape, attrs["strides"], attrs["pads"], attrs["group"])
        want = (shape, [stride, stride], pads, groups)
        assert found == want, f"{name}: graph has {found}, trunk expects {want}"
        clipped = any(c.op_type == "Clip" for c in consumers.get(node.output[0], []))
        assert clipped == relu6, f"{name}: ReLU6 {clipped}, expected {relu6}"
        for suffix, value in (("weight", weight), ("bias", bias)):
            half = value.astype(np.float16)
            assert np.array_equal(half.astype(np.float32), value), f"{name}.{suffix} is not f16"
            tensors[f"{name}.{suffix}"] = half
    assert len(tensors) == 2 * len(expected_layers())
    out = root / "weights" / "objectron-trunk.safetensors"
    save_file(tensors, str(out), metadata={
        "source": "npm @mediapipe/objectron@0.4.1675468480, object_detection_3d_sneakers.tflite",
        "licence": "Apache-2.0",
        "layers": "stem and inverted residual blocks 0-14 (to stride 32)",
    })
    print(f"wrote {out} ({out.stat().st_size} bytes, {sum(t.size for t in tensors.values())} parameters)")

    # Reference features: the graph with a free input size, TensorFlow's padding rule for any
    # size, and the four feature maps as outputs.
    for dim, value in zip(graph.input[0].type.tensor_type.shape.dim, ["n", 3, "h", "w"]):
        if isinstance(value, str):
            dim.dim_param = value
        else:
            dim.dim_value = value
    del graph.value_info[:]
    del graph.output[:]
    for node in convs:
        kept = [a for a in node.attribute if a.name != "pads"]
        del node.attribute[:]
        node.attribute.extend(kept)
        node.attribute.append(helper.make_attribute("auto_pad", "SAME_UPPER"))
    for key, name in FEATURES.items():
        graph.output.append(helper.make_tensor_value_info(name, onnx.TensorProto.FLOAT, None))
    session = onnxruntime.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])

    fixtures = root / "tests" / "fixtures" / "objectron"
    fixtures.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(26)
    h, w = 80, 96
    yy, xx = np.mgrid[0:h, 0:w] / np.array([h, w])[:, None, None]
    smooth = np.stack([np.sin(6 * xx + 2 * c) * np.cos(4 * yy - c) for c in range(3)], axis=-1)
    rgb = np.clip(0.5 + 0.35 * smooth + 0.15 * rng.standard_normal((h, w, 3)), 0, 1)
    png = fixtures / "input.png"
    Image.fromarray((rgb * 255).round().astype(np.uint8)).save(png)
    pixels = np.asarray(Image.open(png), dtype=np.float32) / 255.0
    x = pixels.transpose(2, 0, 1)[None].copy()
    outputs = session.run(list(FEATURES.values()), {graph.input[0].name: x})
    reference = {key: out.astype(np.float32) for key, out in zip(FEATURES, outputs)}
    save_file(reference, str(fixtures / "reference.safetensors"))
    for key, out in reference.items():
        print(f"{key}: {list(out.shape)}, |max| {np.abs(out).max():.3f}")


if __name__ == "__main__":
    main(sys.argv[1], Path(sys.argv[2]))
