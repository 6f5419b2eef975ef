"""EfficientNet-Lite0 (ImageNet) from its legacy torch pickle to ONNX, without torch.

Conventions (REFERENCE §3, established against every BN layer's running
statistics and by classifying photographs): TensorFlow "SAME" padding, ReLU6,
BatchNorm eps 1e-3 folded into the preceding bias-free convolution, no
squeeze-excitation, skip connection on stride-1 blocks whose width is kept.
Input normalisation (x - 127) / 128 is *not* in the graph: the runtime applies
the manifest's preprocess mean/std.

The exported graph ends at ``_conv_head -> _bn1 -> ReLU6`` ([B, 1280, 7, 7]) and
flattens the grid row-major into tokens [B, 49, 1280] (token = h * 7 + w).
A second graph adds global average pooling and ``_fc`` for verification.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx

from .onnx_graph import STEM, GraphBuilder

BN_EPS = 1e-3
INPUT_SIZE = 224
INPUT_MEAN = 127.0
INPUT_STD = 128.0
# Stage stride by output width: the EfficientNet-B0/Lite0 stage table
# (16 s1, 24 s2, 40 s2, 80 s2, 112 s1, 192 s2, 320 s1); only the first block of a stage strides.
STAGE_STRIDE_BY_WIDTH = {16: 1, 24: 2, 40: 2, 80: 2, 112: 1, 192: 2, 320: 1}


class EfficientNetError(ValueError):
    pass


@dataclass
class Block:
    index: int
    in_ch: int
    out_ch: int
    expand: bool
    mid_ch: int
    kernel: int
    stride: int

    @property
    def skip(self) -> bool:
        return self.stride == 1 and self.in_ch == self.out_ch


def describe_blocks(state: dict) -> list[Block]:
    blocks = []
    index = 0
    previous_out = state["_conv_stem.weight"].shape[0]
    while f"_blocks.{index}._depthwise_conv.weight" in state:
        prefix = f"_blocks.{index}."
        expand = prefix + "_expand_conv.weight" in state
        dw = state[prefix + "_depthwise_conv.weight"]
        project = state[prefix + "_project_conv.weight"]
        if prefix + "_se_reduce.weight" in state:
            raise EfficientNetError(f"block {index} has squeeze-excitation weights: this is not a Lite model")
        out_ch = project.shape[0]
        if out_ch not in STAGE_STRIDE_BY_WIDTH:
            raise EfficientNetError(f"block {index} has unexpected output width {out_ch}")
        first_of_stage = not blocks or blocks[-1].out_ch != out_ch
        blocks.append(
            Block(
                index=index,
                in_ch=previous_out,
                out_ch=out_ch,
                expand=expand,
                mid_ch=dw.shape[0],
                kernel=dw.shape[2],
                stride=STAGE_STRIDE_BY_WIDTH[out_ch] if first_of_stage else 1,
            )
        )
        previous_out = out_ch
        index += 1
    if len(blocks) != 16:
        raise EfficientNetError(f"found {len(blocks)} blocks, EfficientNet-Lite0 has 16")
    return blocks


def same_pads(size: int, kernel: int, stride: int) -> tuple[int, int, int]:
    """TensorFlow SAME padding for a static size: (pad_before, pad_after, output_size)."""
    out = -(-size // stride)
    total = max((out - 1) * stride + kernel - size, 0)
    return total // 2, total - total // 2, out


def fold_bn(weight: np.ndarray, state: dict, bn: str) -> tuple[np.ndarray, np.ndarray]:
    gamma = state[bn + ".weight"].astype(np.float64)
    beta = state[bn + ".bias"].astype(np.float64)
    mean = state[bn + ".running_mean"].astype(np.float64)
    var = state[bn + ".running_var"].astype(np.float64)
    scale = gamma / np.sqrt(var + BN_EPS)
    folded_w = weight.astype(np.float64) * scale.reshape(-1, *([1] * (weight.ndim - 1)))
    folded_b = beta - mean * scale
    return folded_w.astype(np.float32), folded_b.astype(np.float32)


class _Converter:
    def __init__(self, state: dict, fold: bool):
        self.state = state
        self.fold = fold
        self.g = GraphBuilder("efficientnet_lite0")
        self.size = INPUT_SIZE
        self.prebn: list[tuple[str, str]] = []  # (bn name, pre-BN value) when not folding

    def conv_bn(self, x: str, conv: str, bn: str, stride: int, groups: int, relu6: bool) -> str:
        weight = self.state[conv + ".weight"]
        kernel = weight.shape[2]
        before, after, out = same_pads(self.size, kernel, stride)
        pads = [before, before, after, after]  # ONNX: [h_begin, w_begin, h_end, w_end]
        if self.fold:
            w, b = fold_bn(weight, self.state, bn)
            y = self.g.op(
                "Conv", [x, self.g.weight(conv + ".weight", w), self.g.weight(conv + ".bias", b)],
                name=conv, kernel_shape=[kernel, kernel], strides=[stride, stride], pads=pads, group=groups,
            )
        else:
            pre = self.g.op(
                "Conv", [x, self.g.weight(conv + ".weight", weight)],
                name=conv, kernel_shape=[kernel, kernel], strides=[stride, stride], pads=pads, group=groups,
            )
            self.prebn.append((bn, pre))
            y = self.g.op(
                "BatchNormalization",
                [pre] + [self.g.weight(f"{bn}.{p}", self.state[f"{bn}.{p}"]) for p in ("weight", "bias", "running_mean", "running_var")],
                name=bn, epsilon=BN_EPS,
            )
        self.size = out
        if relu6:
            y = self.g.op("Clip", [y, self.g.const(0.0, np.float32), self.g.const(6.0, np.float32)], name=bn + "_relu6")
        return y

    def features(self, x: str) -> str:
        y = self.conv_bn(x, "_conv_stem", "_bn0", stride=2, groups=1, relu6=True)
        for block in describe_blocks(self.state):
            p = f"_blocks.{block.index}."
            inp = y
            if block.expand:
                y = self.conv_bn(y, p + "_expand_conv", p + "_bn0", stride=1, groups=1, relu6=True)
            y = self.conv_bn(y, p + "_depthwise_conv", p + "_bn1", stride=block.stride, groups=block.mid_ch, relu6=True)
            y = self.conv_bn(y, p + "_project_conv", p + "_bn2", stride=1, groups=1, relu6=False)
            if block.skip:
                y = self.g.op("Add", [y, inp], name=p + "skip")
        y = self.conv_bn(y, "_conv_head", "_bn1", stride=1, groups=1, relu6=True)
        if self.size != 7:
            raise EfficientNetError(f"final grid is {self.size}x{self.size}, expected 7x7")
        return y


def build_tokens_graph(state: dict) -> onnx.ModelProto:
    """pixel_values [B,3,224,224] (already normalised) -> tokens [B,49,1280]."""
    conv = _Converter(state, fold=True)
    x = conv.g.input("pixel_values", "float32", ["batch", 3, INPUT_SIZE, INPUT_SIZE])
    feat = conv.features(x)
    channels = state["_conv_head.weight"].shape[0]
    flat = conv.g.op("Reshape", [feat, conv.g.const([0, channels, -1])], name="flatten_grid")
    tokens = conv.g.op("Transpose", [flat], name="grid_to_tokens", perm=[0, 2, 1])
    conv.g.output(tokens, "tokens", "float32", ["batch", 49, channels])
    return conv.g.model(doc="EfficientNet-Lite0 ImageNet feature grid as tokens (aeronav builder)")


# Where the tokens graph is cut into a stem and a trunk: the output of block 7, at 14 x 14. The
# layers before it hold the largest activations (up to 96 x 112 x 112 floats per image); after it
# they are small enough that six images' take about one image's stem memory, and on two threads one
# image leaves them part idle. Earlier cuts ran faster in a batch but needed more memory
# (bench/README.md, "Session 18").
STEM_CUT = "_blocks.7.skip_out"


def check_split(tokens_path: Path, stem_path: Path, trunk_path: Path) -> dict:
    """The stem then the trunk must give the tokens graph's tokens bit for bit, for the photographs
    one per stem call and the trunk over all of them, as aeronav runs them."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 2
    batch, _ = photo_batch()
    open_ = lambda p: ort.InferenceSession(str(p), options, providers=["CPUExecutionProvider"])  # noqa: E731
    whole, stem, trunk = open_(tokens_path), open_(stem_path), open_(trunk_path)
    expected = np.concatenate([whole.run(["tokens"], {"pixel_values": batch[i:i + 1]})[0] for i in range(len(batch))])
    stems = np.concatenate([stem.run([STEM], {"pixel_values": batch[i:i + 1]})[0] for i in range(len(batch))])
    found = trunk.run(["tokens"], {STEM: stems})[0]
    if found.shape != expected.shape or not np.array_equal(found, expected):
        gap = float(np.abs(found - expected).max()) if found.shape == expected.shape else float("inf")
        raise EfficientNetError(f"stem + trunk differ from the tokens graph (max |difference| {gap:.3e}, "
                                f"shapes {found.shape} and {expected.shape}): expected the same bits")
    return {"cut": STEM_CUT, "stem_shape": list(stems.shape), "images": len(batch), "bit_identical": True}


def build_classifier_graph(state: dict, fold: bool = True) -> tuple[onnx.ModelProto, list[str]]:
    """Verification graph: features -> global average pool -> _fc -> probabilities.

    With ``fold=False`` BatchNormalization stays explicit and every pre-BN
    activation is also an output, for comparison with the running statistics.
    Returns the model and the BN layer names of the extra outputs, in order.
    """
    conv = _Converter(state, fold=fold)
    x = conv.g.input("pixel_values", "float32", ["batch", 3, INPUT_SIZE, INPUT_SIZE])
    feat = conv.features(x)
    pooled = conv.g.op("GlobalAveragePool", [feat], name="avgpool")
    flat = conv.g.op("Flatten", [pooled], name="flatten", axis=1)
    logits = conv.g.op("Gemm", [flat, conv.g.weight("_fc.weight", state["_fc.weight"]), conv.g.weight("_fc.bias", state["_fc.bias"])],
                       name="_fc", transB=1)
    probs = conv.g.op("Softmax", [logits], name="softmax", axis=1)
    conv.g.output(probs, "probabilities", "float32", ["batch", 1000])
    names = []
    for bn, value in conv.prebn:
        conv.g.outputs.append(onnx.helper.make_tensor_value_info(value, onnx.TensorProto.FLOAT, None))
        names.append(bn)
    return conv.g.model(), names


# --- verification -------------------------------------------------------------------------

TEST_IMAGES = ("coffee.png", "chelsea.png", "rocket.jpg", "astronaut.png")
IMAGENET_CAT_CLASSES = range(281, 286)  # tabby, tiger cat, Persian, Siamese, Egyptian cat


def skimage_data_dir() -> Path:
    """scikit-image's bundled data folder, found without importing skimage.data (which may use pooch)."""
    import importlib.util

    spec = importlib.util.find_spec("skimage")
    if spec is None or not spec.submodule_search_locations:
        raise EfficientNetError("scikit-image is not installed in this Python; it ships the test photographs")
    return Path(list(spec.submodule_search_locations)[0]) / "data"


def load_photo(path: Path) -> np.ndarray:
    """RGB uint8 HWC: short side resized to 256 (bilinear), centre crop 224."""
    from PIL import Image

    with Image.open(path) as img:
        img = img.convert("RGB")
        w, h = img.size
        scale = 256 / min(w, h)
        new_w, new_h = max(256, round(w * scale)), max(256, round(h * scale))
        img = img.resize((new_w, new_h), Image.BILINEAR)
        left, top = (new_w - INPUT_SIZE) // 2, (new_h - INPUT_SIZE) // 2
        img = img.crop((left, top, left + INPUT_SIZE, top + INPUT_SIZE))
        return np.asarray(img, dtype=np.uint8)


def photo_batch(names=TEST_IMAGES) -> tuple[np.ndarray, dict]:
    data = skimage_data_dir()
    images, hashes = [], {}
    for name in names:
        path = data / name
        if not path.exists():
            raise EfficientNetError(f"scikit-image does not ship {path}")
        hashes[name] = hashlib.sha256(path.read_bytes()).hexdigest()
        images.append(load_photo(path))
    pixels = np.stack(images).astype(np.float32)  # NHWC 0..255
    normalised = (pixels - INPUT_MEAN) / INPUT_STD
    return np.ascontiguousarray(normalised.transpose(0, 3, 1, 2)), hashes


def classify_and_check(classifier_path: Path, tokens_path: Path, state: dict) -> dict:
    """Classify the photographs; check labels, tokens-vs-classifier consistency and BN statistics."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 2
    batch, hashes = photo_batch()
    classifier = ort.InferenceSession(str(classifier_path), options, providers=["CPUExecutionProvider"])
    probs = classifier.run(["probabilities"], {"pixel_values": batch})[0]
    results = {}
    for i, name in enumerate(TEST_IMAGES):
        order = np.argsort(-probs[i])[:5]
        results[name] = {
            "sha256": hashes[name],
            "top5": [{"class": int(c), "probability": round(float(probs[i, c]), 4)} for c in order],
        }
    coffee_top1 = results["coffee.png"]["top5"][0]["class"]
    if coffee_top1 != 967:
        raise EfficientNetError(f"coffee.png classified as {coffee_top1}, expected 967 (espresso): the conversion is wrong")
    chelsea_top5 = [e["class"] for e in results["chelsea.png"]["top5"]]
    if not any(c in IMAGENET_CAT_CLASSES for c in chelsea_top5):
        raise EfficientNetError(f"chelsea.png top-5 {chelsea_top5} has no cat class (281-285): the conversion is wrong")

    # The tokens graph must carry exactly the features the classifier pools.
    tokens_session = ort.InferenceSession(str(tokens_path), options, providers=["CPUExecutionProvider"])
    tokens = tokens_session.run(["tokens"], {"pixel_values": batch})[0]
    pooled = tokens.mean(axis=1)
    logits = pooled @ state["_fc.weight"].T + state["_fc.bias"]
    from_tokens = np.exp(logits - logits.max(axis=1, keepdims=True))
    from_tokens /= from_tokens.sum(axis=1, keepdims=True)
    token_gap = float(np.abs(from_tokens - probs).max())
    if token_gap > 1e-4:
        raise EfficientNetError(f"tokens graph disagrees with the classifier graph (max prob gap {token_gap:.2e})")
    return {"images": results, "tokens_vs_classifier_max_abs": token_gap, "tokens_shape": list(tokens.shape)}


def bn_statistics_check(state: dict, work: Path) -> dict:
    """Compare pre-BN activation statistics on the photographs with each BN's running statistics.

    A wrong padding, activation or input scaling shifts the activations of the
    layers after it, so per-channel means stop tracking running_mean. Reported:
    the median over BN layers of the correlation between the batch mean and
    running_mean across channels, and of log(batch var / running var).
    """
    import onnxruntime as ort

    model, names = build_classifier_graph(state, fold=False)
    path = work / "efficientnet_lite0_bn_check.onnx"
    onnx.save(model, str(path))
    options = ort.SessionOptions()
    options.intra_op_num_threads = 2
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    batch, _ = photo_batch()
    outputs = session.run(None, {"pixel_values": batch})[1:]
    correlations, log_var_ratios = [], []
    for bn, act in zip(names, outputs):
        mean = act.mean(axis=(0, 2, 3))
        var = act.var(axis=(0, 2, 3))
        running_mean = state[bn + ".running_mean"]
        running_var = state[bn + ".running_var"]
        if np.std(mean) > 0 and np.std(running_mean) > 0:
            correlations.append(float(np.corrcoef(mean, running_mean)[0, 1]))
        log_var_ratios.append(float(np.median(np.log((var + 1e-8) / (running_var + 1e-8)))))
    path.unlink()
    summary = {
        "bn_layers": len(names),
        "median_mean_correlation": round(float(np.median(correlations)), 4),
        "min_mean_correlation": round(float(np.min(correlations)), 4),
        "median_log_var_ratio": round(float(np.median(log_var_ratios)), 4),
    }
    return summary
