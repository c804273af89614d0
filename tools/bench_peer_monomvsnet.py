#!/usr/bin/env python3
"""Times one configuration of the PyTorch peer, MonoMVSNet, on the CPU, in this process, and prints one JSON line.

    tools/.venv/bin/python tools/bench_peer_monomvsnet.py --peer DIR --mode infer|train \
        [--size 512x640] [--views 5] [--iters 1] [--threads 2] [--seed 0] [--ckpt FILE] [--count-ops]

DIR is a checkout of MonoMVSNet (its `models/` package is imported from there at run time; nothing of it is copied
here). The network is built with the settings of its DTU scripts (scripts/test_dtu_dypcd.sh, scripts/train_dtu.sh and
the argparse defaults they rely on): 4 stages, 8/8/4/4 depth hypotheses, depth interval ratios 0.5/0.5/0.5/0.5,
group correlation 8/8/4/4, inverse depth, reg2d regularisers with 8 base channels, FPN with 8 base channels,
attention temperature 2, mono-depth sampling, TEED edge guidance, FMT attention with cross-view position encoding,
and its frozen Depth Anything V2-Small (vits). Its weights are random (seeded) unless
`DIR/pre_trained_weights/depth_anything_v2_vits.pth`, `DIR/pre_trained_weights/TEED_model.pth` or `--ckpt` exist:
timing and memory do not depend on them.

Inputs are synthetic and of the shapes the peer's DTU loaders give (batch 1): V images (normalised) and their raw
uint8 copies [1, 3, H, W], per-stage projection matrices [1, V, 2, 4, 4] of a ring rig looking at a scene 425-934 mm
away (DTU's depth_min 425, interval 2.5 x 1.06, 192 hypotheses), depth_values [1, 192] for inference as the test
loader gives and [1, 2] (min, max) for training as the training loader gives, and for training per-stage ground-truth
depth [1, H/s, W/s] and masks (a smooth depth field in the range, a central mask over 80 % of the pixels).

`infer`: model.eval(), 1 warm-up + `iters` timed forwards in torch.inference_mode(). `train`: model.train() (as its
train_sample), 1 warm-up + `iters` timed steps of forward + its DTU training loss (dtu_loss: cross-entropy on every
stage + 0.01 x the relative-consistency loss at the last stage) + backward; no optimizer step. Printed: {config,
mode, size, views, seconds (mean of the timed runs), first_s, times_s, iters, peak_rss_bytes (VmHWM of this process),
rss_after_import_bytes (VmRSS once torch and the peer are imported: the library's own share of the peak),
rss_before_run_bytes (and the model and inputs built), torch_version, threads, weights, params, settings, output}.

Patched at run time (monkeypatching, the checkout is left as it is):
- where torch has no `torch.jit.script` (torch 2.16 removed it), the decorator is the identity: the peer scripts one
  activation, `models/AF/Fsmish.py`'s smish, which then runs eagerly (same values; TorchScript on the CPU would
  fuse its element-wise ops, so the peer may be a little slower than on an older torch);
- `torch.load` of a missing `pre_trained_weights/*` file returns a marker that `load_state_dict` skips (the peer's
  constructor loads both weight files unconditionally), and `torch.load` maps to the CPU (TEED's load has no
  map_location);
- `DepthAnythingV2.process_tensor` keeps the tensor on its device (it moves it to CUDA/MPS whenever one exists);
- with random Depth Anything weights the bias of its last convolution (before the final ReLU) is set to 0.1: with
  the random bias a ReLU may give an all-zero (constant) map, and the peer's min-max normalisation of the mono depth
  then divides by zero;
- training: the BatchNorm1d over the [B, 16] camera vectors (in its cross-view position encoding) is put in eval mode:
  in training mode it needs a batch > 1 (the peer trains with batch 4 a GPU), and our step is at batch 1;
- `relative_consistency_loss` draws min(sample_n, n // 2) pixel pairs: it draws 2 x 512 x 4^3 = 65,536 distinct pixels
  of the last stage without replacement, more than a small quick-check image has (a no-op at 512x640).
"""

import argparse
import json
import os
import sys
import time


def parse_args():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--peer", default=os.environ.get("MONOMVSNET_DIR"), help="MonoMVSNet checkout (env MONOMVSNET_DIR)")
    p.add_argument("--mode", choices=["infer", "train"], required=True)
    p.add_argument("--size", default="512x640", help="HxW, multiples of 64 like its loaders give (default 512x640)")
    p.add_argument("--views", type=int, default=5)
    p.add_argument("--iters", type=int, default=1, help="timed runs after one warm-up (default 1)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ckpt", default=None, help="optional MonoMVSNet checkpoint (dtu_best.ckpt), loaded if given")
    p.add_argument("--count-ops", action="store_true",
                   help="also run one more step under torch.profiler and count its aten operators (`ops`)")
    p.add_argument("--profile-top", type=int, default=0, metavar="N",
                   help="also run one more step under torch.profiler and list its N aten operators of most self CPU "
                        "time (`top_ops`: name, calls, self seconds), to name a step's cost op by op")
    return p.parse_args()


def count_ops(torch, mm, model, sample, mode):
    """One more step under torch.profiler (CPU activities): `dispatched`, the aten operators the model's code and
    autograd call directly (an aten event whose parent is not an aten event: each is at least one kernel launch on a
    GPU), `all`, every aten event (nested ones included), and `host_reads`, the operators that read a GPU tensor
    back to the host (`.item()`, `nonzero`)."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        step(torch, mm, model, sample, mode)
    aten = [e for e in prof.events() if e.name.startswith("aten::")]
    top = [e for e in aten if e.cpu_parent is None or not e.cpu_parent.name.startswith("aten::")]
    # The operators that make the host wait for a GPU: `.item()` (`_local_scalar_dense`) and the data-dependent
    # shapes of `nonzero` (and what calls it); each is a device->host read on a GPU.
    syncs = [e for e in aten if e.name in ("aten::_local_scalar_dense", "aten::nonzero")]
    return dict(dispatched=len(top), all=len(aten), host_reads=len(syncs))


def top_ops(torch, mm, model, sample, mode, n):
    """One more step under torch.profiler: the `n` operators of most self CPU time, as [name, calls, self s]."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        step(torch, mm, model, sample, mode)
    rows = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)[:n]
    return [[e.key, e.count, round(e.self_cpu_time_total / 1e6, 4)] for e in rows]


def fail(msg):
    print(f"bench_peer_monomvsnet: {msg}", file=sys.stderr)
    sys.exit(2)


def status_bytes(key="VmHWM"):
    """A /proc/self/status figure in bytes: VmHWM (peak resident set so far) or VmRSS (now)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    return None


# The DTU settings of the peer's scripts (test_dtu_dypcd.sh / train_dtu.sh and the argparse defaults).
SETTINGS = dict(
    arch_mode="fpn",
    reg_net="reg2d",
    num_stage=4,
    fpn_base_channel=8,
    reg_channel=8,
    stage_splits=[8, 8, 4, 4],
    depth_interals_ratio=[0.5, 0.5, 0.5, 0.5],
    group_cor=True,
    group_cor_dim=[8, 8, 4, 4],
    inverse_depth=True,
    agg_type="ConvBnReLU3D",
    attn_temp=2.0,
    mono_sampling=True,
    edge_guide=True,
    attention=True,
)
DEPTH_MIN, DEPTH_INTERVAL, INTERVAL_SCALE, NDEPTHS = 425.0, 2.5, 1.06, 192  # DTU cams, its loaders' constants


def import_peer(peer, threads, seed):
    """Sets the threads and seeds, imports torch and the peer's models from the checkout `peer` and patches them
    (see the module's doc). Returns (torch, the peer's models.monomvsnet)."""
    if not os.path.isfile(os.path.join(peer, "models", "monomvsnet.py")):
        fail(f"{peer} is not a MonoMVSNet checkout (no models/monomvsnet.py)")
    # Threads before torch starts its pools.
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = str(threads)
    try:
        import numpy as np
        import torch
    except ImportError as e:
        fail(f"{e}: run tools/setup_venv.sh --peer-only (or --peer) and use tools/.venv/bin/python")
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    np.random.seed(seed)
    # The peer resolves its weights as pre_trained_weights/... relative to the working directory.
    os.chdir(peer)
    sys.path.insert(0, peer)
    if not hasattr(torch.jit, "script"):
        # torch 2.16 dropped TorchScript's `torch.jit.script`; the peer decorates one activation (smish) with it, an
        # optimisation only: the plain function computes the same values (see the module's doc).
        torch.jit.script = lambda fn: fn
    try:
        import models.monomvsnet as mm
        from models.depth_anything_v2.dpt import DepthAnythingV2
    except ImportError as e:
        fail(f"cannot import the peer's models ({e}): run tools/setup_venv.sh --peer-only")
    # Keeps the reference image on its device (the peer moves it to CUDA/MPS whenever one exists).
    DepthAnythingV2.process_tensor = lambda self, tensor: tensor
    real_rc_loss = mm.relative_consistency_loss

    def rc_loss(mv_depth, mono_depth, sample_n=512):
        return real_rc_loss(mv_depth, mono_depth, sample_n=min(sample_n, mv_depth.numel() // 2))

    mm.relative_consistency_loss = rc_loss
    return torch, mm


def build_model(torch, mm, h, w, ckpt=None):
    """MonoMVSNet with SETTINGS; its weight files loaded where present, random otherwise. Returns (model, weights)."""
    weights = {}
    missing = object()
    real_load, real_load_state_dict = torch.load, torch.nn.Module.load_state_dict

    def load(f, *a, **kw):
        if isinstance(f, str) and f.startswith("pre_trained_weights/") and not os.path.exists(f):
            weights[os.path.basename(f)] = "random (file absent)"
            return missing
        kw.setdefault("map_location", "cpu")
        if isinstance(f, str):
            weights[os.path.basename(f)] = "loaded"
        return real_load(f, *a, **kw)

    def load_state_dict(self, state_dict, *a, **kw):
        if state_dict is missing:
            return None
        return real_load_state_dict(self, state_dict, *a, **kw)

    torch.load, torch.nn.Module.load_state_dict = load, load_state_dict
    try:
        model = mm.MonoMVSNet(**SETTINGS, max_h=h, max_w=w)
    finally:
        torch.load, torch.nn.Module.load_state_dict = real_load, real_load_state_dict
    if ckpt:
        model.load_state_dict(torch.load(os.path.abspath(ckpt), map_location="cpu")["model"], strict=True)
        weights["ckpt"] = "loaded " + os.path.basename(ckpt)
    elif weights.get("depth_anything_v2_vits.pth", "").startswith("random"):
        with torch.no_grad():
            model.mono.depth_head.scratch.output_conv2[2].bias.fill_(0.1)
    return model, weights


def make_inputs(torch, h, w, v, mode, seed):
    """One synthetic DTU-like sample of batch 1, as the peer's loaders give it (see the module's doc)."""
    import numpy as np
    import torch.nn.functional as F

    # A reference at the origin and V - 1 sources on a ring (60 mm), each turned to look at the scene centre
    # 680 mm in front of the reference.
    g = torch.Generator().manual_seed(seed)
    raw = [torch.randint(0, 256, (1, 3, h, w), generator=g, dtype=torch.uint8) for _ in range(v)]
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    imgs = [(r.float() / 255.0 - mean) / std for r in raw]
    f = 2.26 * w  # DTU's training cameras: fx ~ 1446 px at 640 px width
    k = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]], dtype=np.float32)
    k[:2] /= 4.0  # the loaders give intrinsics at 1/4 resolution ("stage2"), then scale them per stage
    centre = np.array([0.0, 0.0, 680.0])
    mats = []
    for i in range(v):
        a = i * 1.3
        c = np.zeros(3) if i == 0 else np.array([60.0 * np.cos(a), 60.0 * np.sin(a), 0.0])
        z = (centre - c) / np.linalg.norm(centre - c)
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        r = np.stack([x, y, z])  # world -> camera
        e = np.eye(4, dtype=np.float32)
        e[:3, :3], e[:3, 3] = r, -r @ c
        m = np.zeros((2, 4, 4), dtype=np.float32)
        m[0], m[1, :3, :3] = e, k
        mats.append(m)
    mats = np.stack(mats)
    proj = {}
    for stage, s in (("stage1", 0.5), ("stage2", 1.0), ("stage3", 2.0), ("stage4", 4.0)):
        pm = mats.copy()
        pm[:, 1, :2, :] *= s
        proj[stage] = torch.from_numpy(pm).unsqueeze(0)
    interval = DEPTH_INTERVAL * INTERVAL_SCALE
    if mode == "infer":
        dv = np.arange(DEPTH_MIN, interval * (NDEPTHS - 0.5) + DEPTH_MIN, interval, dtype=np.float32)
    else:
        dv = np.array([DEPTH_MIN, DEPTH_MIN + interval * NDEPTHS], dtype=np.float32)
    depth_values = torch.from_numpy(dv).unsqueeze(0)

    # Training targets: a smooth depth field within the range and a central mask (80 % of the pixels).
    yy, xx = torch.meshgrid(torch.linspace(0, 1, h), torch.linspace(0, 1, w), indexing="ij")
    depth = 560.0 + 180.0 * xx + 60.0 * torch.sin(6.0 * yy) * torch.cos(4.0 * xx)
    mask = torch.zeros(h, w)
    mh, mw = int(h * 0.0528), int(w * 0.0528)  # (1 - 2 x 0.0528)^2 ~ 0.80
    mask[mh : h - mh, mw : w - mw] = 1.0
    depth_ms, mask_ms = {}, {}
    for stage, s in (("stage1", 8), ("stage2", 4), ("stage3", 2), ("stage4", 1)):
        size = (h // s, w // s)
        depth_ms[stage] = F.interpolate(depth[None, None], size=size, mode="nearest")[:, 0]
        mask_ms[stage] = F.interpolate(mask[None, None], size=size, mode="nearest")[:, 0]
    return dict(imgs=imgs, imgs_raw=raw, proj_matrices=proj, depth_values=depth_values, depth=depth_ms, mask=mask_ms)


def prepare(torch, model, mode):
    """eval() for inference; train() as its train_sample for a training step, but for its BatchNorm1d."""
    if mode == "infer":
        model.eval()
    else:
        model.train()
        # Its camera-parameter encoder normalises the [B, 16] camera vectors with a BatchNorm1d, which cannot train
        # at batch 1 (the peer trains at 4 a GPU): that one layer uses its running statistics here.
        for module in model.modules():
            if isinstance(module, torch.nn.BatchNorm1d):
                module.eval()


def step(torch, mm, model, sample, mode):
    """One inference forward, or forward + dtu_loss + backward; returns the depth's sum or the loss."""
    x = (sample["imgs"], sample["imgs_raw"], sample["proj_matrices"], sample["depth_values"])
    if mode == "infer":
        with torch.inference_mode():
            return float(model(*x)["depth"].sum())
    model.zero_grad(set_to_none=True)
    out = model(*x)
    loss = mm.dtu_loss(out, sample["depth"], sample["mask"], stage_lw=[1.0] * 4, inverse_depth=True)[0]
    loss.backward()
    return float(loss.detach())


def main():
    args = parse_args()
    h, w = (int(x) for x in args.size.lower().split("x"))
    if h % 64 or w % 64:
        print(f"bench_peer_monomvsnet: warning: {h}x{w} is not a multiple of 64 (its loaders crop to one)", file=sys.stderr)
    if not args.peer:
        fail("no peer checkout: pass --peer DIR or set MONOMVSNET_DIR (a checkout of JianfeiJ/MonoMVSNet)")
    ckpt = os.path.abspath(args.ckpt) if args.ckpt else None
    torch, mm = import_peer(os.path.abspath(args.peer), args.threads, args.seed)
    rss_import = status_bytes("VmRSS")
    model, weights = build_model(torch, mm, h, w, ckpt)
    sample = make_inputs(torch, h, w, args.views, args.mode, args.seed)
    prepare(torch, model, args.mode)
    rss_ready = status_bytes("VmRSS")

    t0 = time.perf_counter()
    value = step(torch, mm, model, sample, args.mode)
    first = time.perf_counter() - t0
    times = []
    for _ in range(args.iters):
        t1 = time.perf_counter()
        value = step(torch, mm, model, sample, args.mode)
        times.append(time.perf_counter() - t1)
    seconds = sum(times) / len(times) if times else first
    if value != value:  # NaN
        print("bench_peer_monomvsnet: warning: the output is NaN", file=sys.stderr)
    ops = count_ops(torch, mm, model, sample, args.mode) if args.count_ops else None
    top = top_ops(torch, mm, model, sample, args.mode, args.profile_top) if args.profile_top else None
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
    total = sum(p.numel() for p in model.parameters())
    dv = sample["depth_values"][0]
    print(
        json.dumps(
            dict(
                config=f"{args.mode} {h}x{w} V={args.views}",
                mode=args.mode,
                size=[h, w],
                views=args.views,
                seconds=round(seconds, 4),
                first_s=round(first, 4),
                times_s=[round(t, 4) for t in times],
                iters=args.iters,
                peak_rss_bytes=status_bytes("VmHWM"),
                rss_after_import_bytes=rss_import,
                rss_before_run_bytes=rss_ready,
                torch_version=torch.__version__,
                threads=torch.get_num_threads(),
                weights=weights,
                params=dict(total=total, trainable=trainable),
                settings=dict(SETTINGS, depth_range=[round(float(dv[0]), 2), round(float(dv[-1]), 2)],
                              depth_hypotheses_in=int(dv.numel())),
                output=value,
                ops=ops,
                top_ops=top,
            )
        ),
        flush=True,
    )


if __name__ == "__main__":
    main()
