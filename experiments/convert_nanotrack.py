"""Convert NanoTrack v2's ONNX files (as OpenCV's TrackerNano loads them) to Flax weights.

    python experiments/convert_nanotrack.py [ONNX_DIR] [--out rdt_jax/weights/nanotrack_v2.npz]

ONNX_DIR holds ``backbone.onnx`` and ``head.onnx`` (default ``../shared/peers/nanotrackv2``
relative to the repository root). The architecture is read off the ONNX graph by data
flow and must equal ``rdt_jax.matchers.nanotrack.BACKBONE`` / ``HEAD``; every weight is
placed by its node's role (stem, expand, depthwise, SE, project, correlation, tower),
checked against the Flax parameter shapes, and written with the architecture and the
ONNX files' SHA-256 to one npz (write to a temp file, then ``os.replace``).

onnx is needed here only; ``--check`` also runs onnxruntime on random inputs and prints
the largest differences from the Flax port.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import sys
import tempfile
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rdt_jax.matchers import nanotrack as nt  # noqa: E402

DEFAULT_ONNX = ROOT / ".." / "shared" / "peers" / "nanotrackv2"
DEFAULT_OUT = ROOT / "rdt_jax" / "weights" / nt.WEIGHTS_FILE
ONNX_FILES = ("backbone.onnx", "head.onnx")
ACT_OPS = {"Relu": "relu", "HardSwish": "hswish"}


class Graph:
    def __init__(self, model):
        from onnx import helper, numpy_helper

        self.inits = {i.name: numpy_helper.to_array(i).astype(np.float32)
                      for i in model.graph.initializer}
        self.nodes = list(model.graph.node)
        self.attrs = {id(n): {a.name: helper.get_attribute_value(a) for a in n.attribute}
                      for n in self.nodes}
        self.consumers = defaultdict(list)
        for n in self.nodes:
            for t in n.input:
                self.consumers[t].append(n)

    def attr(self, node, key, default=None):
        return self.attrs[id(node)].get(key, default)

    def weight(self, node, i):
        return self.inits[node.input[i]]

    def only_consumer(self, tensor, op=None):
        cs = [c for c in self.consumers[tensor] if op is None or c.op_type == op]
        if len(cs) != 1:
            raise ValueError(f"expected one {op or ''} consumer of {tensor}, got "
                             f"{[c.op_type for c in self.consumers[tensor]]}")
        return cs[0]


def need(cond, what):
    """Like assert, but kept under ``python -O``: the graph must look as the port expects."""
    if not cond:
        raise ValueError(f"unexpected ONNX graph: {what}")


def conv_kernel(w):
    """ONNX OIHW -> Flax HWIO."""
    return np.ascontiguousarray(w.transpose(2, 3, 1, 0))


def pointwise(w):
    """1×1 conv OI11 -> Dense (in, out)."""
    need(w.shape[2:] == (1, 1), f"1x1 conv expected, kernel {w.shape}")
    return np.ascontiguousarray(w[:, :, 0, 0].T)


def read_se(g, mul_in, gap, gate_op):
    """SE / channel attention rooted at GlobalAveragePool ``gap``, gating ``mul_in``.

    Returns ``(params, gated output tensor name, hidden width)``.
    """
    n, mul, fcs = gap, None, []
    while True:
        n = g.only_consumer(n.output[0])
        if n.op_type in ("Gemm", "Conv"):
            w = g.weight(n, 1)
            if n.op_type == "Gemm":
                need(g.attr(n, "transB") == 1 and g.attr(n, "alpha", 1.0) == 1.0
                     and g.attr(n, "beta", 1.0) == 1.0, f"Gemm {n.name} attributes")
                k = w.T
            else:
                k = pointwise(w)
            fcs.append({"kernel": k, "bias": g.weight(n, 2)})
        elif n.op_type == "HardSigmoid":
            need(gate_op == "HardSigmoid", f"{n.name}: sigmoid gate expected")
            alpha, beta = g.attr(n, "alpha"), g.attr(n, "beta", 0.5)
            need(abs(alpha - 1 / 6) < 1e-6 and abs(beta - 0.5) < 1e-6,
                 f"{n.name}: HardSigmoid(1/6, 0.5) expected")
        elif n.op_type == "Sigmoid":
            need(gate_op == "Sigmoid", f"{n.name}: hard-sigmoid gate expected")
        elif n.op_type == "Mul":
            need(mul_in in n.input, f"{n.name} does not gate {mul_in}")
            mul = n
            break
        elif n.op_type not in ("Reshape", "Relu"):
            raise ValueError(f"unexpected {n.op_type} in squeeze-excite after {gap.name}")
    need(len(fcs) == 2, f"two fc layers after {gap.name}, found {len(fcs)}")
    params = {"fc1": fcs[0], "fc2": fcs[1]}
    return params, mul.output[0], fcs[0]["kernel"].shape[1]


def read_backbone(g):
    by_block = defaultdict(list)
    for n in g.nodes:
        m = re.match(r"/features/features\.(\d+)/", n.name)
        if not m:
            raise ValueError(f"backbone node outside /features: {n.name}")
        by_block[int(m.group(1))].append(n)
    params, blocks = {}, []
    (stem,) = [n for n in by_block[0] if n.op_type == "Conv"]
    need(g.attr(stem, "strides") == [2, 2] and g.attr(stem, "pads") == [1, 1, 1, 1],
         "stem conv 3x3, stride 2, padding 1")
    need(g.only_consumer(stem.output[0]).op_type == "HardSwish", "hard-swish after the stem")
    params["stem"] = {"kernel": conv_kernel(g.weight(stem, 1)), "bias": g.weight(stem, 2)}
    for i in range(1, max(by_block) + 1):
        nodes = by_block[i]
        convs = [n for n in nodes if n.op_type == "Conv"]
        (dw,) = [n for n in convs if g.attr(n, "group", 1) > 1]
        w = g.weight(dw, 1)
        need(g.attr(dw, "group") == w.shape[0] and w.shape[1] == 1, f"{dw.name}: depthwise")
        k, s = w.shape[2], g.attr(dw, "strides")[0]
        need(g.attr(dw, "pads") == [k // 2] * 4, f"{dw.name}: padding k // 2")
        p = {"dw": {"kernel": conv_kernel(w), "bias": g.weight(dw, 2)}}
        before = convs[:convs.index(dw)]
        after = convs[convs.index(dw) + 1:]
        expand = 0
        if before:
            (e,) = before
            p["expand"] = {"kernel": pointwise(g.weight(e, 1)), "bias": g.weight(e, 2)}
            expand = p["expand"]["kernel"].shape[1]
        # follow the data from the depthwise output: [SE] act [SE] project
        t, se, se_after, act = dw.output[0], 0, False, None
        while True:
            cs = g.consumers[t]
            gaps = [c for c in cs if c.op_type == "GlobalAveragePool"]
            if gaps:
                p["se"], t, se = read_se(g, t, gaps[0], "HardSigmoid")
                se_after = act is not None
                continue
            (c,) = cs
            if c.op_type in ACT_OPS:
                act = ACT_OPS[c.op_type]
                t = c.output[0]
                continue
            break
        (proj,) = after
        need(c is proj, f"block {i}: {c.name} where the projection conv was expected")
        p["project"] = {"kernel": pointwise(g.weight(proj, 1)), "bias": g.weight(proj, 2)}
        if before:
            e_act = g.only_consumer(before[0].output[0]).op_type
            need(ACT_OPS.get(e_act) == act, f"block {i}: expansion activation {e_act} != {act}")
        residual = any(n.op_type == "Add" for n in nodes)
        blocks.append(nt.Block(int(k), int(expand), int(p["project"]["kernel"].shape[1]), int(s),
                               act, int(se), bool(se_after), residual))
        params[f"block{i}"] = p
    return params, tuple(blocks), int(params["stem"]["kernel"].shape[-1])


def read_head(g):
    params = {}
    depths, width = set(), set()
    for short, onnx_name, tower, pred in (("cls", "corr_pw_cls", "cls_pw_tower", "cls_pred"),
                                          ("reg", "corr_pw_reg", "bbox_pw_tower", "bbox_pred")):
        p = {}
        by = {n.name: n for n in g.nodes}
        for role, sub in (("kernel", "conv_kernel"), ("search", "conv_search")):
            n = by[f"/{onnx_name}/{sub}/{sub}.0/Conv"]
            p[role] = {"kernel": pointwise(g.weight(n, 1)), "bias": g.weight(n, 2)}
        gap = by[f"/{onnx_name}/CA_layer/avg_pool/GlobalAveragePool"]
        p["ca"], _, _ = read_se(g, gap.input[0], gap, "Sigmoid")
        tw = {}
        j = 0
        while f"/{tower}/{tower}.{4 * j}/Conv" in by:
            d = by[f"/{tower}/{tower}.{4 * j}/Conv"]
            need(len(d.input) == 2 and g.attr(d, "group") > 1 and g.attr(d, "pads") == [1] * 4,
                 f"{d.name}: bias-free depthwise 3x3")
            pw = by[f"/{tower}/{tower}.{4 * j + 1}/Conv"]
            clip = g.only_consumer(pw.output[0])
            need(clip.op_type == "Clip", f"ReLU6 (Clip) after {pw.name}")
            lo, hi = (float(g.inits[clip.input[i]]) for i in (1, 2))
            need((lo, hi) == (0.0, 6.0), f"Clip({lo}, {hi}) after {pw.name}")
            tw[f"dw{j}"] = {"kernel": conv_kernel(g.weight(d, 1))}
            tw[f"pw{j}"] = {"kernel": pointwise(g.weight(pw, 1)), "bias": g.weight(pw, 2)}
            width.add(tw[f"pw{j}"]["kernel"].shape[1])
            j += 1
        depths.add(j)
        p["tower"] = tw
        n = by[f"/{pred}/{pred}.0/Conv"] if pred == "bbox_pred" else \
            [m for m in g.nodes if m.output[0] == "output1"][0]
        p["pred"] = {"kernel": pointwise(g.weight(n, 1)), "bias": g.weight(n, 2)}
        if pred == "bbox_pred":
            need(g.only_consumer(n.output[0]).op_type == "Exp", "exp after bbox_pred")
        params[short] = p
    (depth,), (w,) = depths, width
    cls, reg = params["cls"], params["reg"]
    c = cls["kernel"]["kernel"].shape[0]
    spec = nt.HeadSpec(int(c), 8, int(w), int(depth))
    need(cls["ca"]["fc1"]["kernel"].shape[0] == spec.kernel_side ** 2,
         "channel attention over the 8x8 template positions")
    # the Flax head runs both branches stacked: axis 0 = (cls, reg)
    stack = lambda f: {k: np.stack([f(cls)[k], f(reg)[k]]) for k in f(cls)}
    out = {"kernel": stack(lambda b: b["kernel"]), "search": stack(lambda b: b["search"]),
           "ca_fc1": stack(lambda b: b["ca"]["fc1"]), "ca_fc2": stack(lambda b: b["ca"]["fc2"]),
           "cls_pred": cls["pred"], "reg_pred": reg["pred"]}
    for j in range(depth):
        out[f"dw_{j}"] = stack(lambda b: b["tower"][f"dw{j}"])
        out[f"pw_{j}"] = stack(lambda b: b["tower"][f"pw{j}"])
    return out, spec


def expected_ops(blocks, head):
    """Op counts of the graphs the Flax modules implement (nothing unread may remain)."""
    bb = Counter({"Conv": 1, "HardSwish": 1})
    for b in blocks:
        act = "HardSwish" if b.act == "hswish" else "Relu"
        bb["Conv"] += 2 + bool(b.expand)
        bb[act] += 1 + bool(b.expand)
        if b.se:
            bb.update({"GlobalAveragePool": 1, "Gemm": 2, "Relu": 1, "HardSigmoid": 1,
                       "Reshape": 2, "Mul": 1})
        bb["Add"] += b.residual
    hd = Counter({"Conv": 2 * (2 + 2 + 2 * head.depth + 1), "Clip": 2 * head.depth,
                  "Reshape": 6, "Transpose": 2, "MatMul": 2, "GlobalAveragePool": 2,
                  "Relu": 2, "Sigmoid": 2, "Mul": 2, "Exp": 1})
    return +bb, +hd


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def convert(onnx_dir: Path):
    import onnx

    bb_path, hd_path = onnx_dir / "backbone.onnx", onnx_dir / "head.onnx"
    bb_graph, hd_graph = Graph(onnx.load(str(bb_path))), Graph(onnx.load(str(hd_path)))
    bb_params, blocks, stem = read_backbone(bb_graph)
    hd_params, head = read_head(hd_graph)
    for g, want, name in zip((bb_graph, hd_graph), expected_ops(blocks, head),
                             ("backbone", "head")):
        got = Counter(n.op_type for n in g.nodes)
        if got != want:
            raise SystemExit(f"{name}.onnx has ops {dict(got)}, the port implements {dict(want)}")
    if blocks != nt.BACKBONE or stem != nt.STEM or head != nt.HEAD:
        raise SystemExit(f"ONNX architecture differs from rdt_jax.matchers.nanotrack:\n"
                         f"  stem {stem}, blocks {blocks}\n  head {head}")
    flat = nt.flatten_params({"backbone": bb_params, "head": hd_params})
    shapes = nt.expected_shapes()
    if set(flat) != set(shapes):
        raise SystemExit(f"parameter names differ: {sorted(set(flat) ^ set(shapes))[:5]}")
    for k, shp in shapes.items():
        if flat[k].shape != shp:
            raise SystemExit(f"{k}: converted {flat[k].shape} != model {shp}")
    cfg = {**nt.arch_config(),
           "template_size": 127, "search_size": 255,
           "source": {"backbone.onnx": sha256(bb_path), "head.onnx": sha256(hd_path)},
           "origin": "NanoTrack v2 (HonglinChu, Apache-2.0), ONNX files as distributed "
                     "for OpenCV's TrackerNano; converted by experiments/convert_nanotrack.py"}
    return flat, cfg


def write_npz(flat, cfg, out: Path):
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=out.name + ".", suffix=".tmp", dir=out.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, __config__=np.array(json.dumps(cfg, sort_keys=True)),
                                **{k: v.astype(np.float32) for k, v in flat.items()})
        os.chmod(tmp, 0o644)   # mkstemp makes it private; the shipped file is package data
        os.replace(tmp, out)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def check(onnx_dir: Path, out: Path):
    import jax
    import jax.numpy as jnp
    import onnxruntime as ort

    params = nt.load_nanotrack_params(out)
    m = nt.NanoTrackMatcher(network_bgr=False)   # feed the same array to both
    bb = ort.InferenceSession(str(onnx_dir / "backbone.onnx"), providers=["CPUExecutionProvider"])
    hd = ort.InferenceSession(str(onnx_dir / "head.onnx"), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 255, (255, 255, 3)).astype(np.float32)
    ref = bb.run(None, {"input": x.transpose(2, 0, 1)[None]})[0][0].transpose(1, 2, 0)
    got = np.asarray(jax.jit(m.backbone)(params, jnp.asarray(x)))
    print(f"backbone max |diff| {np.abs(got - ref).max():.2e} (max |ref| {np.abs(ref).max():.1f})")
    zf = rng.normal(0, 1, (8, 8, 48)).astype(np.float32)
    xf = rng.normal(0, 1, (16, 16, 48)).astype(np.float32)
    c_ref, r_ref = hd.run(None, {"input1": zf.transpose(2, 0, 1)[None],
                                 "input2": xf.transpose(2, 0, 1)[None]})
    c, r = jax.jit(nt.HEAD_NET.apply)({"params": params["head"]}, jnp.asarray(zf), jnp.asarray(xf))
    print(f"head cls max |diff| {np.abs(np.asarray(c) - c_ref[0].transpose(1, 2, 0)).max():.2e}, "
          f"reg max |diff| {np.abs(np.asarray(r) - r_ref[0].transpose(1, 2, 0)).max():.2e}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("onnx_dir", nargs="?", type=Path, default=DEFAULT_ONNX)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--check", action="store_true", help="compare with onnxruntime")
    a = ap.parse_args(argv)
    missing = [f for f in ONNX_FILES if not (a.onnx_dir / f).is_file()]
    if missing:
        print(f"error: {a.onnx_dir} lacks {', '.join(missing)} (NanoTrack v2's ONNX files)", file=sys.stderr)
        return 2
    flat, cfg = convert(a.onnx_dir)
    write_npz(flat, cfg, a.out)
    n = sum(v.size for v in flat.values())
    print(f"wrote {a.out} ({len(flat)} arrays, {n} parameters, {a.out.stat().st_size} bytes)")
    if a.check:
        check(a.onnx_dir, a.out)


if __name__ == "__main__":
    sys.exit(main())
