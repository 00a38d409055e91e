#!/usr/bin/env python3
"""Train lpnnd's probe-importance network and export it to ONNX.

The network is the LPNN paper's PointNet-style architecture (the baseline configuration):
per-point 1x1 convolutions 30 -> 64 -> 128 -> 256 (ReLU, then BatchNorm), global max and average
pooling concatenated and broadcast to every point, a per-point head 768 -> 256 -> 128 -> 64 -> 1
with 30 % dropout, and a sigmoid: one score per ELP.

Improvements over the paper, each switchable for comparison (--paper turns them all off):
  * input normalisation inside the graph (exposure invariance): lighting features are divided
    by the scene's mean luminance and log-compressed, variances become relative standard
    deviations, so a global exposure factor does not change the scores;
  * labels from the greedy teacher (kept at 10 % by default; --label rank: its soft removal rank);
  * many more Adam steps (the paper took 50), one scene per step, and a validation split.

  * half the paper's layer widths by default (--width-scale 1 restores them): a quarter of the
    arithmetic per ELP, for the inference targets, at the same ROC-AUC on our data;
  * the neighbourhood features 30-41 of layout lpnn-42 (src/features/context.rs), already
    scale-free, passed through as they are (--layout lpnn-30 trains on the paper's 30 alone).

Data: the folder written by `lpnnd dataset` (index.json + one folder per scene with
features.npy [N, 42] f32, rank.npy [N] f32, kept.npy [N, B] u8). Output: an ONNX model
(opset 17, input "features" [1, N, F] float32, output "scores" [1, N, 1]) whose metadata
declares lpnn.feature_layout and lpnn.feature_count, and a parity file with ONNX Runtime's and
JAX's outputs on the same input (the Rust test suite re-checks it).

Scenes are padded to a few fixed sizes with a mask (BatchNorm statistics and pooling ignore the
padding), so JAX compiles the step once per size instead of once per scene.

Usage: python3 training/train.py DATASET_DIR --out models/lpnn.onnx [--steps 3000] [--paper]
"""

import argparse
import functools
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import optax

LAYOUTS = {"lpnn-30": 30, "lpnn-42": 42}
PAPER = 30
LUMINANCE_COLUMNS = [3, 7, 11, 15, 19, 23]
LIGHT_COLUMNS = list(range(24))
RELATIVE_STD_COLUMNS = [24, 27, 28, 29]
BN_EPS = 1e-3
# The paper's widths; --width-scale 0.5 halves every layer (a quarter of the arithmetic).
PAPER_WIDTHS = [64, 128, 256]
PAPER_HEAD = [256, 128, 64]


def masked_mean(v, mask):
    """Mean over the real (unpadded) points of v [N, C]; mask [N] is 1 for real points."""
    return jnp.sum(v * mask[:, None], axis=0) / jnp.maximum(jnp.sum(mask), 1.0)


def normalise(x, mask, enabled):
    """Exposure-invariant inputs: [N, F] raw features -> [N, F] (context columns pass through)."""
    if not enabled:
        return x
    scale = jnp.mean(masked_mean(x[:, LUMINANCE_COLUMNS], mask)) + 1e-12
    light = jnp.log1p(jnp.maximum(x[:, :24], 0.0) / scale)
    lum_std = jnp.log1p(jnp.sqrt(jnp.maximum(x[:, 24:25], 0.0)) / scale)
    geometry = x[:, 25:27]
    rgb_std = jnp.log1p(jnp.sqrt(jnp.maximum(x[:, 27:30], 0.0)) / scale)
    return jnp.concatenate([light, lum_std, geometry, rgb_std, x[:, PAPER:]], axis=1)


def init(key, features, scale):
    widths = [int(w * scale) for w in PAPER_WIDTHS]
    head = [int(w * scale) for w in PAPER_HEAD]
    params = {"enc": [], "head": []}
    fan_in = features
    for width in widths:
        key, k = jax.random.split(key)
        params["enc"].append({
            "w": jax.random.normal(k, (fan_in, width)) * np.sqrt(2.0 / fan_in),
            "b": jnp.zeros(width),
            "gamma": jnp.ones(width),
            "beta": jnp.zeros(width),
        })
        fan_in = width
    fan_in = widths[-1] * 3  # local + global max + global mean
    for width in head + [1]:
        key, k = jax.random.split(key)
        params["head"].append({"w": jax.random.normal(k, (fan_in, width)) * np.sqrt(2.0 / fan_in), "b": jnp.zeros(width)})
        fan_in = width
    stats = [{"mean": jnp.zeros(w), "var": jnp.ones(w)} for w in widths]
    return params, stats


def forward(params, stats, x, mask, *, normalised, train, key=None):
    """Logits for one scene's points [N, F] (mask [N]: 1 = real point); returns (logits [N], batch statistics)."""
    h = normalise(x, mask, normalised)
    batch_stats = []
    for layer, running in zip(params["enc"], stats):
        h = jax.nn.relu(h @ layer["w"] + layer["b"])
        if train:
            mean = masked_mean(h, mask)
            var = masked_mean((h - mean) ** 2, mask)
            batch_stats.append({"mean": mean, "var": var})
        else:
            mean, var = running["mean"], running["var"]
        h = layer["gamma"] * (h - mean) / jnp.sqrt(var + BN_EPS) + layer["beta"]
    glob = jnp.concatenate([jnp.max(jnp.where(mask[:, None] > 0, h, -jnp.inf), axis=0), masked_mean(h, mask)])
    h = jnp.concatenate([h, jnp.broadcast_to(glob, (h.shape[0], glob.shape[0]))], axis=1)
    for i, layer in enumerate(params["head"]):
        h = h @ layer["w"] + layer["b"]
        if i + 1 < len(params["head"]):
            h = jax.nn.relu(h)
            if train and i < 2:  # the paper's two dropout layers
                key, k = jax.random.split(key)
                keep = jax.random.bernoulli(k, 0.7, h.shape)
                h = jnp.where(keep, h / 0.7, 0.0)
    return h[:, 0], batch_stats


def load(dataset, layout):
    with open(os.path.join(dataset, "index.json")) as f:
        index = json.load(f)
    if index.get("layout") != "lpnn-42":
        sys.exit(f"{dataset}: layout {index.get('layout')!r}, this trainer reads lpnn-42 (and its lpnn-30 prefix)")
    scenes = []
    for s in index["scenes"]:
        folder = os.path.join(dataset, s["name"])
        scenes.append({
            **s,
            "x": np.load(os.path.join(folder, "features.npy")).astype(np.float32)[:, :LAYOUTS[layout]],
            "rank": np.load(os.path.join(folder, "rank.npy")).astype(np.float32),
            "kept": np.load(os.path.join(folder, "kept.npy")).astype(np.float32),
        })
    return index, scenes


def auc(scores, labels):
    """ROC-AUC by the rank-sum formula (ties averaged)."""
    labels = labels.astype(bool)
    n_pos, n_neg = labels.sum(), (~labels).sum()
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    order = np.argsort(scores, kind="stable")
    ranks = np.empty(len(scores))
    sorted_scores = scores[order]
    i = 0
    while i < len(scores):
        j = i
        while j + 1 < len(scores) and sorted_scores[j + 1] == sorted_scores[i]:
            j += 1
        ranks[order[i:j + 1]] = (i + j) / 2 + 1
        i = j + 1
    return float((ranks[labels].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def padded(n):
    """The padded size of a scene with n points: the next power of two, at least 256."""
    return max(256, 1 << (n - 1).bit_length())


def pad(v, size):
    return np.concatenate([v, np.zeros((size - len(v),) + v.shape[1:], v.dtype)])


def train(scenes, args):
    key = jax.random.PRNGKey(args.seed)
    key, k = jax.random.split(key)
    params, stats = init(k, scenes[0]["x"].shape[1], args.width_scale)
    schedule = optax.cosine_decay_schedule(args.lr, args.steps)
    opt = optax.adam(schedule)
    opt_state = opt.init(params)
    soft = args.label == "rank" and not args.paper

    def loss_fn(p, x, mask, target, k):
        logits, batch_stats = forward(p, stats, x, mask, normalised=not args.paper, train=True, key=k)
        bce = optax.sigmoid_binary_cross_entropy(logits, target)
        return jnp.sum(bce * mask) / jnp.sum(mask), batch_stats

    @jax.jit
    def step(p, o, x, mask, target, k):
        (loss, batch_stats), grads = jax.value_and_grad(loss_fn, has_aux=True)(p, x, mask, target, k)
        updates, o = opt.update(grads, o, p)
        return optax.apply_updates(p, updates), o, loss, batch_stats

    train_scenes = [s for s in scenes if s["split"] == "train"]
    batches = []
    for s in train_scenes:
        n, size = len(s["x"]), padded(len(s["x"]))
        target = s["rank"] if soft else s["kept"][:, args.label_budget]
        batches.append(tuple(jnp.asarray(v) for v in (pad(s["x"], size), pad(np.ones(n, np.float32), size), pad(target.astype(np.float32), size))))
    rng = np.random.default_rng(args.seed)
    momentum = 0.99
    for i in range(args.steps):
        x, mask, target = batches[rng.integers(len(batches))]
        key, k = jax.random.split(key)
        params, opt_state, loss, batch_stats = step(params, opt_state, x, mask, target, k)
        stats = [{"mean": momentum * r["mean"] + (1 - momentum) * b["mean"], "var": momentum * r["var"] + (1 - momentum) * b["var"]} for r, b in zip(stats, batch_stats)]
        if (i + 1) % max(1, args.steps // 10) == 0:
            print(f"step {i + 1}/{args.steps}: loss {float(loss):.4f}", file=sys.stderr)
    # Settle BatchNorm's statistics on the final weights: the mean over training scenes of each
    # scene's batch statistics (what training normalised with), instead of a lagging running average.
    settled = [{"mean": jnp.zeros_like(r["mean"]), "var": jnp.zeros_like(r["var"])} for r in stats]
    for x, mask, _ in batches:
        _, b = forward(params, stats, x, mask, normalised=not args.paper, train=True, key=jax.random.PRNGKey(0))
        settled = [{"mean": a["mean"] + c["mean"] / len(batches), "var": a["var"] + c["var"] / len(batches)} for a, c in zip(settled, b)]
    return params, settled


def predict(params, stats, x, paper):
    """Inference scores for one scene's points [N, F], padded like training (one compile per size)."""
    n = len(x)
    size = padded(n)
    scores, _ = _predict(params, stats, jnp.asarray(pad(x, size)), jnp.asarray(pad(np.ones(n, np.float32), size)), paper=paper)
    return np.asarray(scores)[:n]


@functools.partial(jax.jit, static_argnames="paper")
def _predict(params, stats, x, mask, paper):
    logits, batch_stats = forward(params, stats, x, mask, normalised=not paper, train=False)
    return jax.nn.sigmoid(logits), batch_stats


def export(params, stats, paper, layout, configuration_name, path):
    """Writes the network as ONNX, folded for inference: the points as rows of a 2-D matrix, so each
    layer is one Gemm (+ Relu, which ONNX Runtime fuses); every BatchNorm folded into the layer
    after it (exact for any sign); the global feature folded into the head's first bias."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    nodes, inits = [], []

    def const(name, value, dtype=np.float32):
        inits.append(numpy_helper.from_array(np.asarray(value, dtype=dtype), name))
        return name

    def op(kind, inputs, name, **attrs):
        nodes.append(helper.make_node(kind, inputs, [name], name=name, **attrs))
        return name

    width = LAYOUTS[layout]
    x = op("Reshape", ["features", const("rows", [-1, width], np.int64)], "points")
    if not paper:
        starts = lambda name, lo, hi: [const(name + "_s", [lo], np.int64), const(name + "_e", [hi], np.int64), const(name + "_a", [1], np.int64)]
        sl = lambda name, lo, hi: op("Slice", [x] + starts(name, lo, hi), name)
        lum = op("Concat", [sl(f"lum{c}", c, c + 1) for c in LUMINANCE_COLUMNS], "lum", axis=1)
        scale = op("Add", [op("ReduceMean", [lum], "lum_mean", axes=[0, 1], keepdims=1), const("eps", 1e-12)], "scale")
        one = const("one", 1.0)
        zero = const("zero", 0.0)
        relative = lambda name, v: op("Log", [op("Add", [op("Div", [v, scale], name + "_rel"), one], name + "_1p")], name)
        light = relative("light", op("Max", [sl("light_raw", 0, 24), zero], "light_pos"))
        lum_std = relative("lum_std", op("Sqrt", [op("Max", [sl("lumvar", 24, 25), zero], "lumvar_pos")], "lumstd"))
        geometry = sl("geometry", 25, 27)
        rgb_std = relative("rgb_std", op("Sqrt", [op("Max", [sl("rgbvar", 27, 30), zero], "rgbvar_pos")], "rgbstd"))
        parts = [light, lum_std, geometry, rgb_std] + ([sl("context", PAPER, width)] if width > PAPER else [])
        x = op("Concat", parts, "normalised", axis=1)
    # BatchNorm after layer i is y = a * scale + shift; layer i + 1 reads y @ W + b
    # = a @ (scale[:, None] * W) + (shift @ W + b).
    h, scale, shift = x, None, None
    for i, (layer, running) in enumerate(zip(params["enc"], stats)):
        w, b = np.asarray(layer["w"]), np.asarray(layer["b"])
        if scale is not None:
            w, b = scale[:, None] * w, b + shift @ w
        h = op("Relu", [op("Gemm", [h, const(f"enc{i}_w", w), const(f"enc{i}_b", b)], f"enc{i}_gemm")], f"enc{i}_relu")
        scale = np.asarray(layer["gamma"]) / np.sqrt(np.asarray(running["var"]) + BN_EPS)
        shift = np.asarray(layer["beta"]) - scale * np.asarray(running["mean"])
    # The last BatchNorm reaches the pooled features too: the mean of a * scale + shift is
    # mean(a) * scale + shift, and its max is max(a) * scale + shift where scale >= 0, min(a) * scale +
    # shift where it is negative.
    first = params["head"][0]
    w, b = np.asarray(first["w"]), np.asarray(first["b"])
    c = w.shape[0] // 3  # rows for the point's own feature, then global max and mean
    w_local, w_max, w_mean = w[:c], w[c:2 * c], w[2 * c:]
    gmax = op("ReduceMax", [h], "global_max", axes=[0], keepdims=1)
    if np.any(scale < 0):
        gmin = op("ReduceMin", [h], "global_min", axes=[0], keepdims=1)
        gmax = op("Where", [const("scale_negative", scale < 0, bool), gmin, gmax], "global_extreme")
    gmean = op("ReduceMean", [h], "global_mean", axes=[0], keepdims=1)
    glob = op("Concat", [gmax, gmean], "global", axis=1)
    w_glob = np.concatenate([scale[:, None] * w_max, scale[:, None] * w_mean])
    bias = b + shift @ (w_local + w_max + w_mean)
    head_bias = op("Gemm", [glob, const("head0_w_global", w_glob), const("head0_b", bias)], "head0_bias")
    h = op("Relu", [op("Gemm", [h, const("head0_w_local", scale[:, None] * w_local), head_bias], "head0_gemm")], "head0_relu")
    for i, layer in enumerate(params["head"][1:], start=1):
        h = op("Gemm", [h, const(f"head{i}_w", layer["w"]), const(f"head{i}_b", layer["b"])], f"head{i}_gemm")
        if i + 1 < len(params["head"]):
            h = op("Relu", [h], f"head{i}_relu")
    op("Reshape", [op("Sigmoid", [h], "point_scores"), const("scores_shape", [1, -1, 1], np.int64)], "scores")
    graph = helper.make_graph(
        nodes, "lpnn_importance",
        [helper.make_tensor_value_info("features", TensorProto.FLOAT, [1, "N", width])],
        [helper.make_tensor_value_info("scores", TensorProto.FLOAT, [1, "N", 1])],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="lpnnd training/train.py")
    model.ir_version = 8
    for k, v in {"lpnn.feature_layout": layout, "lpnn.feature_count": str(width), "lpnn.configuration": configuration_name}.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    onnx.checker.check_model(model, full_check=True)
    onnx.save(model, path)


def configuration(args):
    if args.paper:
        return "paper"
    return f"normalised, {args.layout}, widths x{args.width_scale:g}, " + ("soft greedy rank" if args.label == "rank" else f"kept at budget column {args.label_budget}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset")
    ap.add_argument("--out", required=True)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--paper", action="store_true", help="the paper's configuration: raw lpnn-30 inputs, 0/1 labels")
    ap.add_argument("--layout", choices=sorted(LAYOUTS), default="lpnn-42", help="the features the model reads (--paper implies lpnn-30)")
    ap.add_argument("--width-scale", type=float, default=0.5, help="multiplies every layer width (1: the paper's network; --paper implies 1)")
    ap.add_argument("--label", choices=["rank", "kept"], default="kept", help="soft greedy rank, or the 0/1 kept-at-budget label (--paper: kept)")
    ap.add_argument("--label-budget", type=int, default=1, help="which kept.npy column is the 0/1 label (default 1: kept at 10 %%)")
    args = ap.parse_args()
    if args.paper:
        args.layout = "lpnn-30"
        args.width_scale = 1.0
    index, scenes = load(args.dataset, args.layout)
    params, stats = train(scenes, args)

    report = {"configuration": configuration(args), "layout": args.layout, "width_scale": args.width_scale, "steps": args.steps, "budgets": index["budgets"], "splits": {}}
    for split in sorted({s["split"] for s in scenes}):
        chosen = [s for s in scenes if s["split"] == split]
        scores = [predict(params, stats, s["x"], args.paper) for s in chosen]
        entry = {"scenes": len(chosen)}
        for b, budget in enumerate(index["budgets"]):
            aucs = [auc(sc, s["kept"][:, b]) for sc, s in zip(scores, chosen)]
            aucs = [a for a in aucs if a == a]
            entry[f"roc_auc_kept_at_{budget}"] = float(np.mean(aucs)) if aucs else None
        report["splits"][split] = entry
        print(f"{split}: {entry}", file=sys.stderr)

    export(params, stats, args.paper, args.layout, configuration(args), args.out)
    # Parity: ONNX Runtime must reproduce JAX on the same input.
    import onnxruntime as ort
    probe = next(s for s in scenes if s["split"] == "val") if any(s["split"] == "val" for s in scenes) else scenes[0]
    x = probe["x"][:256]
    expected = predict(params, stats, x, args.paper)
    session = ort.InferenceSession(args.out, providers=["CPUExecutionProvider"])
    got = session.run(None, {"features": x[None]})[0][0, :, 0]
    diff = float(np.max(np.abs(got - expected)))
    print(f"parity: max |onnxruntime - jax| = {diff:.3g} over {len(x)} points", file=sys.stderr)
    if diff > 1e-4:
        sys.exit(f"parity check failed: {diff}")
    parity = os.path.splitext(args.out)[0] + ".parity.json"
    with open(parity, "w") as f:
        json.dump({"features": x.tolist(), "scores": expected.tolist(), "max_abs_diff_onnxruntime": diff}, f)
    report["parity_max_abs_diff"] = diff
    with open(os.path.splitext(args.out)[0] + ".train.json", "w") as f:
        json.dump(report, f, indent=2)


if __name__ == "__main__":
    main()
