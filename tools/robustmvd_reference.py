#!/usr/bin/env python3
"""The oracle side of tests/robustmvd_export.rs: samples for tools/export_robustmvd.py, predictions in the folder
layout `m2depth infer` writes, and RobustMVD's depth metrics of those predictions.

    robustmvd_reference.py synthetic --root ROOT --pred PRED --expected JSON [--scale S] [--case CASE] [--overwrite]
        exports three fabricated samples in rmvd's sample-dict format (no rmvd needed) through
        export_robustmvd.export_samples; the Rust test checks the written files against the values below by hand.
        Then writes a prediction per scene (the exported ground truth times a random factor, some pixels 0) and
        the RobustMVD formulas' result in NumPy (`m_rel_ae`, `thresh_inliers` at 1.03, as rmvd/eval/metrics.py
        computes them, transcribed here) per scene and averaged over scenes. CASE (default `good`) names a broken
        sample instead (see BAD_CASES): the export must refuse it, naming the sample.

    robustmvd_reference.py rmvd-probe --rmvd PATH
        exits 0 when this Python imports rmvd from PATH, else prints why.
    robustmvd_reference.py rmvd-fabricate --rmvd PATH --dataset NAME --data-root DIR --samples 0,1
        writes small files at the paths rmvd's sample list names for those samples (images, 16-bit KITTI depth
        PNGs, DTU depth PFMs in mm, Tanks and Temples depth .npz), the formats rmvd's own loaders read.
    robustmvd_reference.py rmvd-score --rmvd PATH --dataset NAME --data-root DIR --export ROOT --pred PRED
                                      --expected JSON
        loads each exported sample through rmvd (`dataset[i]`), checks the exported scene against it (poses,
        intrinsics, depth, range, source order), writes a prediction (its ground truth times a random factor) and
        scores it with rmvd.eval.metrics itself.
"""

import argparse
import json
import os
import sys
import zlib

import numpy as np

sys.dont_write_bytecode = True  # no tools/__pycache__ in the checkout from the tests
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import export_robustmvd as ex  # noqa: E402

# --- the fabricated samples (the Rust test recomputes these values) ------------------------------------------------


def synthetic_pose(v, key):
    """Rotation about y by 0.1 (v - key) rad, translation (0.1 (v - key), 0.01 v, -0.02 v); float32 as rmvd's."""
    a = 0.1 * (v - key)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s, 0.1 * (v - key)], [0, 1, 0, 0.01 * v], [-s, 0, c, -0.02 * v], [0, 0, 0, 1]], np.float32)


def synthetic_intrinsics(v):
    return np.array([[60 + v, 0, 31.5], [0, 61 + v, 23.5], [0, 0, 1]], np.float32)


def synthetic_image(v, h, w):
    """(3, H, W) float32: (7 x + 5 y + 40 c + v) mod 256, plus 0.3 (rounds away)."""
    c, y, x = np.meshgrid(np.arange(3), np.arange(h), np.arange(w), indexing="ij")
    return ((7 * x + 5 * y + 40 * c + v) % 256 + 0.3).astype(np.float32)


def synthetic_depth(h, w):
    """(1, H, W) metres: 1 + 0.05 x + 0.03 y; 0 where (x + 2 y) mod 11 = 0; at (x, y) = (5, 0) NaN, (7, 1) -3,
    (9, 2) inf."""
    y, x = np.mgrid[0:h, 0:w]
    d = (1.0 + 0.05 * x + 0.03 * y).astype(np.float32)
    d[(x + 2 * y) % 11 == 0] = 0
    d[0, 5], d[1, 7], d[2, 9] = np.nan, -3.0, np.inf
    return d[None]


def synthetic_samples():
    """Three samples: a key view in the middle of 5 (48 x 64, given range), the middle of 3 (40 x 56, no range: rmvd
    computes it from the depth), the first of 2 (48 x 64, no name)."""
    out = []
    for name, views, key, (h, w), rng in (
        ("scanA/key000002", 5, 2, (48, 64), (0.9, 5.0)),
        ("kittiB/key11", 3, 1, (40, 56), None),
        (None, 2, 0, (48, 64), (0.5, 6.0)),
    ):
        s = {
            "images": [synthetic_image(v, h, w) for v in range(views)],
            "poses": [synthetic_pose(v, key) for v in range(views)],
            "intrinsics": [synthetic_intrinsics(v) for v in range(views)],
            "keyview_idx": key,
            "depth": synthetic_depth(h, w),
        }
        if rng is not None:
            s["depth_range"] = rng
        if name is not None:
            s["_name"] = name
        out.append(s)
    return out


def _break(sample, case):
    s = dict(sample)
    if case == "depth-shape":
        s["depth"] = s["depth"][:, :-8]
    elif case == "key-out-of-range":
        s["keyview_idx"] = 5
    elif case == "pose-not-rigid":
        p = [x.copy() for x in s["poses"]]
        p[3][:3, :3] *= 2.0
        s["poses"] = p
    elif case == "images-0-1":
        s["images"] = [x / 255.0 for x in s["images"]]
    elif case == "range-inverted":
        s["depth_range"] = (5.0, 0.9)
    elif case == "one-view":
        for k in ("images", "poses", "intrinsics"):
            s[k] = s[k][:1]
        s["keyview_idx"] = 0
    elif case == "missing-poses":
        del s["poses"]
    else:
        raise SystemExit(f"unknown case {case!r}")
    return s


BAD_CASES = ("depth-shape", "key-out-of-range", "pose-not-rigid", "images-0-1", "range-inverted", "one-view",
             "missing-poses")

# --- RobustMVD's formulas (rmvd/eval/metrics.py), in NumPy -----------------------------------------------------------


def m_rel_ae(gt, pred):
    """mean |pred - gt| / gt over gt > 0, x 100; NaN without valid pixels (rmvd: valid_mean, nan_to_num of ae/gt)."""
    mask = gt > 0
    if not mask.any():
        return float("nan")
    return float(np.mean(np.abs(pred[mask] - gt[mask]) / gt[mask]) * 100.0)


def thresh_inliers(gt, pred, thresh=1.03):
    """share of gt > 0 pixels with 0 < max(gt / pred, pred / gt) < thresh, x 100; pred = 0 is an outlier."""
    mask = gt > 0
    if not mask.any():
        return float("nan")
    g, p = gt[mask].astype(np.float64), pred[mask].astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        r1 = np.nan_to_num(g / p, nan=thresh + 1, posinf=thresh + 1, neginf=thresh + 1)
        r2 = np.nan_to_num(p / g, nan=0, posinf=0, neginf=0)
    m = np.maximum(r1, r2)
    return float(np.mean((0 < m) & (m < thresh)) * 100.0)


# --- predictions ---------------------------------------------------------------------------------------------------


def perturbed(gt, seed):
    """gt x exp(N(0, 0.03)) at valid pixels, about 2 % of them 0 (a missing prediction), random depth elsewhere."""
    rng = np.random.default_rng(seed)
    pred = gt * np.exp(rng.normal(0.0, 0.03, gt.shape))
    pred[rng.random(gt.shape) < 0.02] = 0.0
    invalid = ~(gt > 0)
    pred[invalid] = rng.uniform(0.5, 5.0, gt.shape)[invalid]
    return pred.astype(np.float32)


def write_prediction(pred_root, scene, key, sources, pred):
    """`m2depth infer`'s layout: {pred}/{scene}/depth/{key:08}.pfm and scan.json at the stored size."""
    d = os.path.join(pred_root, scene, "depth")
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, f"{key:08d}.pfm"), "wb") as f:
        f.write(ex.pfm_1ch(pred))
    record = {"scan": scene, "size": [int(pred.shape[0]), int(pred.shape[1])], "views": 1 + len(sources[:1]),
              "view_ids": None, "sources": {str(key): list(sources[:1])}}
    with open(os.path.join(pred_root, scene, "scan.json"), "w") as f:
        json.dump(record, f, indent=2)


def read_pfm(path):
    with open(path, "rb") as f:
        assert f.readline().strip() == b"Pf"
        w, h = map(int, f.readline().split())
        scale = float(f.readline())
        data = np.frombuffer(f.read(), dtype="<f4" if scale < 0 else ">f4")
    return np.flipud(data.reshape(h, w)).astype(np.float32)


def summary(per_scene):
    vals = list(per_scene.values())
    return {
        "scenes": per_scene,
        # rmvd: results_per_sample.mean() (pandas skips NaN)
        "mean": {k: float(np.nanmean([v[k] for v in vals])) for k in ("absrel", "inliers103")},
        "count": int(sum(np.isfinite(v["absrel"]) for v in vals)),
    }


def cmd_synthetic(args):
    samples = synthetic_samples()
    if args.case != "good":
        samples = [_break(samples[0], args.case)] + samples[1:]
    try:
        names = ex.export_samples(list(enumerate(samples)), args.root, dataset="synthetic.robustmvd.mvd",
                                  scale=args.scale, overwrite=args.overwrite)
    except ex.ExportError as e:
        print(f"export_robustmvd: error: {e}", file=sys.stderr)
        return 1
    per_scene = {}
    for i, (name, s) in enumerate(zip(names, samples)):
        key = s["keyview_idx"]
        gt = read_pfm(os.path.join(args.root, name, "depths", f"{key:08d}.pfm"))  # as exported, scaled
        pred = perturbed(gt, seed=100 + i)
        sources = ex.source_order(len(s["images"]), key, "nearest")
        write_prediction(args.pred, name, key, sources, pred)
        # RobustMVD's units: divide the scale out again.
        g, p = gt / np.float32(args.scale), pred / np.float32(args.scale)
        per_scene[name] = {"absrel": m_rel_ae(g, p), "inliers103": thresh_inliers(g, p)}
    with open(args.expected, "w") as f:
        json.dump(summary(per_scene), f, indent=2)
    return 0


# --- with RobustMVD itself -----------------------------------------------------------------------------------------


def _dataset(args):
    rmvd = ex.import_rmvd(args.rmvd)
    return rmvd, rmvd.create_dataset(args.dataset, root=args.data_root, verbose=False)


def cmd_probe(args):
    try:
        ex.import_rmvd(args.rmvd)
        import rmvd.eval.metrics

        assert callable(rmvd.eval.metrics.m_rel_ae) and callable(rmvd.eval.metrics.thresh_inliers)
    except Exception as e:  # noqa: BLE001  (the reason is the message)
        print(f"{type(e).__name__}: {e}")
        return 1
    return 0


def _seed(path):
    return zlib.crc32(path.encode("utf-8"))


def _image(path, h, w, seed):
    from PIL import Image

    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w]
    base = np.stack([(3 * x + 2 * y) % 256, (x * y) % 256, (5 * x + 7 * y) % 256], axis=-1)
    img = ((base + rng.integers(0, 40, (h, w, 3))) % 256).astype(np.uint8)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    Image.fromarray(img, "RGB").save(path)


def _depth_field(h, w, lo, hi, seed):
    """A smooth field in lo .. hi with ~10 % holes (0)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w]
    t = 0.5 + 0.25 * np.sin(x / 7.0 + rng.uniform(0, 6)) + 0.2 * np.cos(y / 5.0) + 0.05 * rng.random((h, w))
    d = lo + (hi - lo) * np.clip(t, 0, 1)
    d[rng.random((h, w)) < 0.1] = 0
    return d


def cmd_fabricate(args):
    from PIL import Image

    _, ds = _dataset(args)
    h, w = args.height, args.width
    written = set()
    for i in ex.parse_indices(args.samples, len(ds)):
        sample = ds.samples[ds._allowed_indices[i]]
        base = os.path.join(ds.root, getattr(sample, "base", "") or "")
        items = []
        for key, val in sample.data.items():
            items += [(key, v) for v in (val if isinstance(val, list) else [val])]
        for key, obj in items:
            if not hasattr(obj, "path"):
                continue
            path = os.path.join(base, obj.path)
            if path in written:
                continue
            written.add(path)
            os.makedirs(os.path.dirname(path), exist_ok=True)
            kind = type(obj).__name__
            seed = _seed(os.path.relpath(path, ds.root))  # the same files wherever the data root is
            if kind.endswith("Image"):
                _image(path, h, w, seed)
            elif kind == "KITTIDepth":  # 16-bit PNG, depth x 256, 0 = none (rmvd asserts max > 255)
                d = _depth_field(h, w, 3.0, 60.0, seed)
                Image.fromarray(np.round(d * 256).astype(np.uint16)).save(path)
            elif kind == "DTUDepth":  # PFM in mm (rmvd divides by 1000)
                d = _depth_field(h, w, 450.0, 900.0, seed).astype(np.float32)
                d[0, 0] = np.nan
                with open(path, "wb") as f:
                    f.write(ex.pfm_1ch(d))
            elif kind == "TanksAndTemplesDepth":  # .npz, arr_0, metres
                d = _depth_field(h, w, 1.0, 25.0, seed).astype(np.float32)
                d[0, 0] = np.inf
                with open(path, "wb") as f:
                    np.savez(f, d)
            else:
                print(f"{ds.name} sample {i}: no fabricator for {kind} ({path})", file=sys.stderr)
                return 1
    print(f"fabricated {len(written)} files under {ds.root}", file=sys.stderr)
    return 0


def _read_cam(path):
    with open(path) as f:
        rows = [ln.split() for ln in f if ln.strip()]
    assert rows[0] == ["extrinsic"] and rows[5] == ["intrinsic"], path
    e = np.array(rows[1:5], np.float64)
    k = np.array(rows[6:9], np.float64)
    return e, k, [float(v) for v in rows[9]]


def cmd_score(args):
    _, ds = _dataset(args)
    import rmvd.eval.metrics as metrics
    with open(os.path.join(args.export, ex.EXPORT_MARKER)) as f:
        record = json.load(f)
    scale = float(record["scale"])
    per_scene, checks = {}, {"pose": 0.0, "intrinsics": 0.0, "depth": 0.0, "range": 0.0, "image": 0.0}
    orders = {}
    for n, (scene, index) in enumerate(sorted(record["scenes"].items(), key=lambda kv: kv[1])):
        s = ds[index]
        key = int(s["keyview_idx"])
        root = os.path.join(args.export, scene)
        # The exported scene against rmvd's own sample.
        for v in range(len(s["images"])):
            e, k, line = _read_cam(os.path.join(root, "cams", f"{v:08d}_cam.txt"))
            want = np.array(s["poses"][v], np.float64)
            want[:3, 3] *= scale
            checks["pose"] = max(checks["pose"], float(np.abs(e - want).max()))
            checks["intrinsics"] = max(checks["intrinsics"], float(np.abs(k - s["intrinsics"][v]).max()))
            lo, hi = (float(x) * scale for x in s["depth_range"])
            checks["range"] = max(checks["range"], abs(line[0] - lo) / lo, abs(line[1] - hi) / hi)
            from PIL import Image

            img = np.asarray(Image.open(os.path.join(root, "images", f"{v:08d}.png")).convert("RGB"), np.float64)
            checks["image"] = max(checks["image"], float(np.abs(img.transpose(2, 0, 1) - s["images"][v]).max()))
        gt_ours = read_pfm(os.path.join(root, "depths", f"{key:08d}.pfm"))
        gt = np.asarray(s["depth"][0], np.float32)
        want = gt.astype(np.float64) * scale
        rel = np.abs(gt_ours - want) / np.maximum(want, 1e-30)
        checks["depth"] = max(checks["depth"], float(rel.max()))  # relative (0 where both are 0)
        with open(os.path.join(root, "pair.txt")) as f:
            toks = f.read().split()
        orders[scene] = {"key": key, "ref": int(toks[1]), "sources": [int(t) for t in toks[3::2]]}
        # The prediction, in rmvd's units, and in ours (scaled) for eval-depth.
        pred = perturbed(gt, seed=200 + n)
        sources = orders[scene]["sources"]
        write_prediction(args.pred, scene, key, sources, (pred * np.float32(scale)).astype(np.float32))
        per_scene[scene] = {
            "absrel": float(metrics.m_rel_ae(gt=gt, pred=pred, output_scaling_factor=100.0)),
            "inliers103": float(metrics.thresh_inliers(gt=gt, pred=pred, thresh=1.03, output_scaling_factor=100.0)),
        }
    out = summary(per_scene)
    out["export_check"] = checks
    out["orders"] = orders
    with open(args.expected, "w") as f:
        json.dump(out, f, indent=2)
    return 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    sy = sub.add_parser("synthetic")
    sy.add_argument("--root", required=True)
    sy.add_argument("--pred", required=True)
    sy.add_argument("--expected", required=True)
    sy.add_argument("--scale", type=float, default=1000.0)
    sy.add_argument("--case", default="good", choices=("good",) + BAD_CASES)
    sy.add_argument("--overwrite", action="store_true")
    pr = sub.add_parser("rmvd-probe")
    pr.add_argument("--rmvd", required=True)
    for name in ("rmvd-fabricate", "rmvd-score"):
        p = sub.add_parser(name)
        p.add_argument("--rmvd", required=True)
        p.add_argument("--dataset", required=True)
        p.add_argument("--data-root", required=True)
        if name == "rmvd-fabricate":
            p.add_argument("--samples", required=True)
            p.add_argument("--height", type=int, default=48)
            p.add_argument("--width", type=int, default=64)
        else:
            p.add_argument("--export", required=True)
            p.add_argument("--pred", required=True)
            p.add_argument("--expected", required=True)
    args = ap.parse_args(argv)
    return {"synthetic": cmd_synthetic, "rmvd-probe": cmd_probe, "rmvd-fabricate": cmd_fabricate,
            "rmvd-score": cmd_score}[args.cmd](args)


if __name__ == "__main__":
    sys.exit(main())
