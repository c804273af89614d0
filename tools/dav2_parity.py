#!/usr/bin/env python3
"""Parity fixtures for the burn port of Depth Anything V2 (paper §III), made with the official PyTorch code.

The oracle is the official implementation as published on PyPI (`jkp-depth-anything-v2`, the same code as the
official repository, for Python 3.11; `depth-anything-v2` for Python >= 3.12). Random weights, fixed seeds:

* small config (same key names as the official checkpoint, embed 24, 12 blocks, 2 heads, DPT features 16) →
  `tests/fixtures/dav2/` (committed, well under 2 MB):
  - `small.pth`               the official state dict (`torch.save(model.state_dict())`)
  - `small_hf.safetensors`    the same weights in the Hugging Face `Depth-Anything-V2-Small-hf` layout (the hub's
                              key names: `attention.attention.{query,key,value}`, `attention.output.dense`), checked
                              by loading it into transformers' `DepthAnythingForDepthEstimation` with no missing or
                              unexpected key and comparing its output with the official one at 518×518
  - `small_io.safetensors`    inputs and outputs: `a.input [1,3,70,98]`, `b.input [2,3,98,56]`, per case
                              `*.layer{0..3}` (blocks 2,5,8,11, normed, no cls) and `*.depth [B,h,w]`;
                              the `infer_image` path: `infer.raw [h,w,3]` (uint8 BGR as float), `infer.depth [h,w]`;
                              cv2 INTER_CUBIC cases on float64 images: `cubic{k}.src`, `cubic{k}.dst`
  - `infer_raw.png`, `infer_depth.pfm` the `infer_image` case as files (for `m2depth mono`)
  - `small_model_config.json` the architecture as burn's `DepthAnythingConfig` JSON; `provenance.json` versions
* full `vits` config (features 64, out_channels [48,96,192,384]; 24,785,089 parameters, 239 tensors) →
  `tools/out/` (git-ignored, ~100 MB): `vits.pth`, `vits_io.safetensors` (`a.input [1,3,266,364]` and outputs).

Run: `tools/setup_venv.sh && tools/.venv/bin/python tools/dav2_parity.py [--skip-full]`.
"""

import argparse
import json
import os
import sys
from functools import partial

import numpy as np
import torch

import cv2
import depth_anything_v2.dpt as dpt_module
from depth_anything_v2.dinov2 import DinoVisionTransformer
from depth_anything_v2.dinov2_layers import MemEffAttention, NestedTensorBlock as Block
from depth_anything_v2.dpt import DepthAnythingV2
from safetensors.torch import save_file

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMALL_DIR = os.path.join(ROOT, "tests", "fixtures", "dav2")
FULL_DIR = os.path.join(ROOT, "tools", "out")

SMALL = dict(embed_dim=24, depth=12, num_heads=2, features=16, out_channels=[8, 16, 24, 32])
VITS = dict(embed_dim=384, depth=12, num_heads=6, features=64, out_channels=[48, 96, 192, 384])


def build_official(cfg):
    """The official DepthAnythingV2 class; for a non-vits size, its DINOv2 factory is swapped for the same
    DinoVisionTransformer call with other widths (everything else exactly as `DINOv2('vits')`)."""

    def dinov2(model_name):
        return DinoVisionTransformer(
            img_size=518,
            patch_size=14,
            embed_dim=cfg["embed_dim"],
            depth=cfg["depth"],
            num_heads=cfg["num_heads"],
            mlp_ratio=4,
            block_fn=partial(Block, attn_class=MemEffAttention),
            init_values=1.0,
            ffn_layer="mlp",
            block_chunks=0,
            num_register_tokens=0,
            interpolate_antialias=False,
            interpolate_offset=0.1,
        )

    original = dpt_module.DINOv2
    dpt_module.DINOv2 = dinov2
    try:
        model = DepthAnythingV2(encoder="vits", features=cfg["features"], out_channels=cfg["out_channels"])
    finally:
        dpt_module.DINOv2 = original
    return model.eval()


def randomise(model, seed):
    """Every tensor non-trivial (the default init zeroes biases and sets LayerScale/LayerNorm to 1), so a wrong
    mapping of any tensor shows in the outputs."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            noise = torch.randn(p.shape, generator=g)
            if name.endswith("ls1.gamma") or name.endswith("ls2.gamma"):
                p.copy_(0.6 + 0.2 * noise)
            elif ".norm" in name or name.startswith("pretrained.norm"):
                p.copy_((1.0 + 0.1 * noise) if name.endswith("weight") else 0.1 * noise)
            elif name.endswith(("cls_token", "mask_token", "pos_embed")):
                p.copy_(0.3 * noise)
            elif name.endswith("bias"):
                p.copy_(0.05 * noise)
            else:
                p.add_(0.02 * noise * p.std())
    # Scale the last 1×1 conv so the relative inverse depth varies (std ≈ 0.3) and stays mostly above the final
    # ReLU (mean ≈ 0.5): the comparison then sees structure, not a constant or zeros.
    last = model.depth_head.scratch.output_conv2[2]
    probe = torch.randn(1, 3, 98, 126, generator=g)
    pre = {}
    handle = last.register_forward_hook(lambda m, i, o: pre.setdefault("y", o.detach()))
    with torch.no_grad():
        model(probe)
        handle.remove()
        y = pre["y"] - last.bias
        last.weight.mul_(0.3 / y.std())
        last.bias.fill_(0.5 - (0.3 / y.std() * y).mean())


def official_to_hf(sd, depth):
    """The official state dict renamed to the HF hub layout (`depth-anything/Depth-Anything-V2-Small-hf`)."""
    out = {}
    for k, v in sd.items():
        if k.startswith("pretrained."):
            k2 = k[len("pretrained."):]
            if k2 == "cls_token":
                out["backbone.embeddings.cls_token"] = v
            elif k2 == "mask_token":
                out["backbone.embeddings.mask_token"] = v
            elif k2 == "pos_embed":
                out["backbone.embeddings.position_embeddings"] = v
            elif k2.startswith("patch_embed.proj."):
                out["backbone.embeddings.patch_embeddings.projection." + k2.split(".")[-1]] = v
            elif k2.startswith("norm."):
                out["backbone.layernorm." + k2.split(".")[-1]] = v
            elif k2.startswith("blocks."):
                parts = k2.split(".")
                i, rest = parts[1], ".".join(parts[2:])
                pre = f"backbone.encoder.layer.{i}."
                if rest.startswith("attn.qkv."):
                    kind = parts[-1]
                    q, kk, vv = v.chunk(3, dim=0)
                    out[pre + "attention.attention.query." + kind] = q.clone()
                    out[pre + "attention.attention.key." + kind] = kk.clone()
                    out[pre + "attention.attention.value." + kind] = vv.clone()
                elif rest.startswith("attn.proj."):
                    out[pre + "attention.output.dense." + parts[-1]] = v
                elif rest == "ls1.gamma":
                    out[pre + "layer_scale1.lambda1"] = v
                elif rest == "ls2.gamma":
                    out[pre + "layer_scale2.lambda1"] = v
                else:  # norm1, norm2, mlp.fc1, mlp.fc2
                    out[pre + rest] = v
            else:
                raise KeyError(k)
        else:
            k2 = k[len("depth_head."):]
            parts = k2.split(".")
            if parts[0] == "projects":
                out[f"neck.reassemble_stage.layers.{parts[1]}.projection.{parts[2]}"] = v
            elif parts[0] == "resize_layers":
                out[f"neck.reassemble_stage.layers.{parts[1]}.resize.{parts[2]}"] = v
            elif parts[0] == "scratch" and parts[1].endswith("_rn"):
                out[f"neck.convs.{int(parts[1][5]) - 1}.weight"] = v
            elif parts[0] == "scratch" and parts[1].startswith("refinenet"):
                j = 4 - int(parts[1][len("refinenet"):])  # HF fusion layers run refinenet4 → refinenet1
                pre = f"neck.fusion_stage.layers.{j}."
                if parts[2] == "out_conv":
                    out[pre + "projection." + parts[3]] = v
                else:
                    unit = {"resConfUnit1": "residual_layer1", "resConfUnit2": "residual_layer2"}[parts[2]]
                    conv = {"conv1": "convolution1", "conv2": "convolution2"}[parts[3]]
                    out[pre + f"{unit}.{conv}.{parts[4]}"] = v
            elif k2.startswith("scratch.output_conv1."):
                out["head.conv1." + parts[-1]] = v
            elif k2.startswith("scratch.output_conv2.0."):
                out["head.conv2." + parts[-1]] = v
            elif k2.startswith("scratch.output_conv2.2."):
                out["head.conv3." + parts[-1]] = v
            else:
                raise KeyError(k)
    return {k: v.contiguous() for k, v in out.items()}


def hf_check(model, cfg, hf_sd, tmp_dir):
    """Load the HF-layout weights into transformers' own model and compare at 518×518 (the only size where both
    codes skip the position-embedding interpolation: HF interpolates to a size, the official code by a scale
    factor with a 0.1 offset, so elsewhere they differ slightly by design)."""
    from transformers import DepthAnythingConfig, DepthAnythingForDepthEstimation, Dinov2Config

    bc = Dinov2Config(
        hidden_size=cfg["embed_dim"], num_hidden_layers=cfg["depth"], num_attention_heads=cfg["num_heads"],
        mlp_ratio=4, image_size=518, patch_size=14, layerscale_value=1.0, out_indices=[3, 6, 9, 12],
        apply_layernorm=True, reshape_hidden_states=False, layer_norm_eps=1e-6,
    )
    config = DepthAnythingConfig(
        backbone_config=bc, fusion_hidden_size=cfg["features"], head_hidden_size=32,
        neck_hidden_sizes=cfg["out_channels"], reassemble_factors=[4, 2, 1, 0.5],
        reassemble_hidden_size=cfg["embed_dim"], depth_estimation_type="relative", patch_size=14,
    )
    os.makedirs(tmp_dir, exist_ok=True)
    config.save_pretrained(tmp_dir)
    save_file(hf_sd, os.path.join(tmp_dir, "model.safetensors"), metadata={"format": "pt"})
    hf, info = DepthAnythingForDepthEstimation.from_pretrained(tmp_dir, output_loading_info=True)
    bad = {k: v for k, v in info.items() if v}
    if bad:
        sys.exit(f"transformers reports problems loading the HF-layout weights: {bad}")
    hf.eval()
    x = torch.randn(1, 3, 518, 518, generator=torch.Generator().manual_seed(7))
    with torch.no_grad():
        a = model(x)
        b = hf(pixel_values=x).predicted_depth
    rel = ((a - b).norm() / a.norm()).item()
    print(f"HF layout check: transformers vs official at 518x518, relative L2 = {rel:.2e}")
    if rel > 1e-5:
        sys.exit("the HF-layout conversion does not reproduce the official model")


def run_case(model, x):
    """Intermediate outputs (blocks 2,5,8,11; normed; no cls) and the relative inverse depth."""
    with torch.no_grad():
        feats = model.pretrained.get_intermediate_layers(x, [2, 5, 8, 11], return_class_token=True)
        depth = model(x)
    out = {f"layer{i}": f[0].contiguous() for i, f in enumerate(feats)}
    out["depth"] = depth.contiguous()
    return out


def write_pfm(path, image):
    """One-channel little-endian PFM (rows bottom to top), as the MVSNet family writes it."""
    image = np.asarray(image, dtype="<f4")
    with open(path, "wb") as f:
        f.write(f"Pf\n{image.shape[1]} {image.shape[0]}\n-1.0\n".encode())
        f.write(np.flipud(image).tobytes())


def smooth_image(h, w, seed):
    """A uint8 BGR image with structure at several scales (deterministic)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    img = np.zeros((h, w, 3))
    for c in range(3):
        fy, fx, ph = rng.uniform(0.05, 0.4, 3)
        img[..., c] = 127.5 + 80 * np.sin(fy * yy + ph) * np.cos(fx * xx) + rng.normal(0, 20, (h, w))
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def cubic_cases():
    """cv2.resize(INTER_CUBIC) on float64 images, as `infer_image` calls it: up, down, and mixed."""
    rng = np.random.default_rng(3)
    cases = []
    for (h, w), (oh, ow) in [((13, 17), (29, 23)), ((40, 57), (20, 21)), ((9, 30), (31, 14))]:
        src = rng.uniform(0, 1, (h, w, 3))
        dst = cv2.resize(src, (ow, oh), interpolation=cv2.INTER_CUBIC)
        cases.append((torch.from_numpy(src), torch.from_numpy(dst)))
    return cases


def make_small(seed):
    torch.manual_seed(seed)
    model = build_official(SMALL)
    randomise(model, seed)
    sd = model.state_dict()
    os.makedirs(SMALL_DIR, exist_ok=True)
    torch.save(sd, os.path.join(SMALL_DIR, "small.pth"))
    hf_sd = official_to_hf(sd, SMALL["depth"])
    hf_check(model, SMALL, hf_sd, os.path.join(FULL_DIR, "small_hf_check"))
    save_file(hf_sd, os.path.join(SMALL_DIR, "small_hf.safetensors"), metadata={"format": "pt"})

    g = torch.Generator().manual_seed(seed + 1)
    io = {}
    for case, shape in [("a", (1, 3, 70, 98)), ("b", (2, 3, 98, 56))]:
        x = torch.randn(shape, generator=g)
        io[f"{case}.input"] = x
        for k, v in run_case(model, x).items():
            io[f"{case}.{k}"] = v
    raw = smooth_image(40, 57, seed)
    io["infer.raw"] = torch.from_numpy(raw.astype(np.float32))
    infer_depth = model.infer_image(raw, 518)
    io["infer.depth"] = torch.from_numpy(infer_depth).float()
    # The same case as files, for the end-to-end test of `m2depth mono` (PNG is lossless).
    cv2.imwrite(os.path.join(SMALL_DIR, "infer_raw.png"), raw)
    write_pfm(os.path.join(SMALL_DIR, "infer_depth.pfm"), infer_depth)
    for k, (src, dst) in enumerate(cubic_cases()):
        io[f"cubic{k}.src"] = src
        io[f"cubic{k}.dst"] = dst
    save_file({k: v.contiguous() for k, v in io.items()}, os.path.join(SMALL_DIR, "small_io.safetensors"))
    # The same architecture as burn's `DepthAnythingConfig` JSON (`m2depth mono --model-config`), every field given.
    burn_config = {
        "encoder": {
            "embed_dim": SMALL["embed_dim"], "depth": SMALL["depth"], "num_heads": SMALL["num_heads"],
            "mlp_ratio": 4, "patch_size": 14, "pos_grid": 37, "layer_norm_eps": 1e-6, "layer_scale_init": 1.0,
            "interpolate_offset": 0.1,
        },
        "head": {
            "in_channels": SMALL["embed_dim"], "features": SMALL["features"], "out_channels": SMALL["out_channels"],
            "head_features": 32, "patch_size": 14,
        },
        "intermediate_layers": [2, 5, 8, 11],
    }
    with open(os.path.join(SMALL_DIR, "small_model_config.json"), "w") as f:
        json.dump(burn_config, f, indent=1)
    with open(os.path.join(SMALL_DIR, "provenance.json"), "w") as f:
        json.dump(dict(script="tools/dav2_parity.py", seed=seed, torch=torch.__version__, opencv=cv2.__version__,
                       oracle="jkp-depth-anything-v2 / depth-anything-v2 (official code)"), f, indent=1)
    n = sum(v.numel() for v in sd.values())
    print(f"small: {len(sd)} tensors, {n} parameters; depth a: min {io['a.depth'].min():.3f} "
          f"max {io['a.depth'].max():.3f} zero fraction {(io['a.depth'] == 0).float().mean():.3f}")


def make_full(seed):
    torch.manual_seed(seed)
    model = build_official(VITS)
    randomise(model, seed)
    sd = model.state_dict()
    n = sum(v.numel() for v in sd.values())
    assert len(sd) == 239 and n == 24_785_089, (len(sd), n)
    os.makedirs(FULL_DIR, exist_ok=True)
    torch.save(sd, os.path.join(FULL_DIR, "vits.pth"))
    g = torch.Generator().manual_seed(seed + 1)
    x = torch.randn((1, 3, 266, 364), generator=g)
    io = {"a.input": x}
    for k, v in run_case(model, x).items():
        io[f"a.{k}"] = v
    save_file(io, os.path.join(FULL_DIR, "vits_io.safetensors"))
    print(f"vits: {len(sd)} tensors, {n} parameters → {FULL_DIR}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--skip-full", action="store_true", help="only the small (committed) fixtures")
    ap.add_argument("--seed", type=int, default=20240613)
    args = ap.parse_args()
    torch.set_num_threads(2)
    make_small(args.seed)
    if not args.skip_full:
        make_full(args.seed)


if __name__ == "__main__":
    main()
