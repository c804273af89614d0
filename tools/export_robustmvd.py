#!/usr/bin/env python3
"""Writes a RobustMVD test set (github.com/lmb-freiburg/robustmvd) in this project's scene layout, for Table III.

    export_robustmvd.py --rmvd PATH --dataset NAME --out ROOT [--data-root DIR] [--samples 0,5,10-19]
                        [--scale S] [--source-order nearest|list] [--overwrite]

--rmvd is the RobustMVD checkout (the folder that holds `rmvd/`), put first on sys.path; NAME is an rmvd dataset
name, e.g. `kitti.robustmvd.mvd`, `dtu.robustmvd.mvd`, `tanks_and_temples.robustmvd.mvd`, `eth3d.robustmvd.mvd`;
--data-root is the dataset's folder (default: the one in rmvd's `rmvd/data/paths.toml`). Each sample
`dataset[i]` (images, intrinsics, poses, keyview_idx, depth, depth_range; rmvd/data/README.md "Data format")
becomes one scene:

    ROOT/SCENE/images/{id:08}.png        the sample's views, id = the view's index in the sample
    ROOT/SCENE/cams/{id:08}_cam.txt      E = the sample's pose, K = its intrinsics, depth line `min max`
    ROOT/SCENE/pair.txt                  one reference, the key view, and every other view as its sources
    ROOT/SCENE/depths/{key:08}.pfm       the key view's ground truth (0 = no ground truth)
    ROOT/SCENE/robustmvd.json            where the scene came from (dataset, sample index and name, key view,
                                         each view's file in the dataset)
    ROOT/scenes.txt, ROOT/robustmvd_export.json   the scenes written (a scene list for `--list`), the settings

SCENE is the sample's name with every character outside [A-Za-z0-9._-] replaced by `_` (`scan1/key000000` ->
`scan1_key000000`; a name several samples share gets `_{index:04d}` appended). Conventions, from rmvd's code:
- poses map key-view coordinates into each view's camera (`p_cur = pose @ p_ref`, rmvd's _preprocess_sample makes
  the key view the reference): MVSNet's world -> camera extrinsic as it is, with the key view's frame as the world;
- intrinsics per view, pixel centres at integer coordinates (rmvd's plane sweep grids are `torch.arange`), the
  convention of our cams: written unchanged;
- images are 3 x H x W float32 in 0..255: written as 8-bit PNG, rounded;
- depth (1 x H x W, metres; invalid = 0, and anything not finite or <= 0 is written as 0) and depth_range (min, max;
  where a sample has none, rmvd's compute_depth_range: the valid ground truth's min and max);
- sources: `nearest` (default) orders them by |index - keyview_idx|, ties to the lower index, which is rmvd's own
  `view_ordering="nearest"`; for the unstructured sets (DTU, Tanks and Temples, ETH3D: key view first, sources in
  the view selection's order) that is the sample's order, for KITTI (21 frames, key in the middle) it is the
  neighbouring frames first. `list` keeps the sample's order. The pair file's scores are ranks (n, n - 1, ...).
- --scale multiplies depths, depth ranges and translations (rmvd: metres; `--scale 1000` writes millimetres, the
  units of the DTU test set). abs-rel and the inlier ratio do not depend on it; eval-depth's mae, e2 and e4 are in
  the written units.

Every scene is written into ROOT/.partial-PID/ and renamed into place when complete; ROOT must be empty or absent,
or an earlier export of the same dataset by this tool (ROOT/robustmvd_export.json), and a scene that is already
there is replaced only with --overwrite and only when it is one of ours (it has robustmvd.json).

Needs NumPy for the writing (`export_samples` takes any iterable of rmvd sample dicts, so it runs without rmvd);
reading a dataset needs what rmvd's import needs (torch, torchvision, pillow, pandas, pytoml, tqdm, opencv,
scikit-image, matplotlib, tensorboard, dill; NumPy < 2, as rmvd uses np.NaN and nan_to_num(copy=False)). rmvd's
utils import `torch._six`, which torch 2 removed: when it is missing this tool provides the one name rmvd takes from
it (`string_classes`)."""

import argparse
import json
import os
import re
import shutil
import struct
import sys
import types
import zlib

import numpy as np

EXPORT_MARKER = "robustmvd_export.json"
SCENE_MARKER = "robustmvd.json"
SCENE_LIST = "scenes.txt"
SOURCE_ORDERS = ("nearest", "list")


class ExportError(Exception):
    """Bad input or a refused output folder; the message names the sample or the file."""


# --- files ---------------------------------------------------------------------------------------------------------


def _write_atomic(path, data):
    """Writes bytes under a temporary name beside `path`, then renames it over `path`."""
    tmp = f"{path}.tmp-{os.getpid()}"
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        try:
            os.remove(tmp)
        except OSError:
            pass
        raise ExportError(f"{path}: cannot write ({e.strerror or e})") from e


def png_rgb8(rgb):
    """An 8-bit RGB PNG of an H x W x 3 uint8 array (zlib from the standard library; no imaging package)."""
    h, w, c = rgb.shape
    assert c == 3 and rgb.dtype == np.uint8
    raw = np.concatenate([np.zeros((h, 1), np.uint8), rgb.reshape(h, w * 3)], axis=1).tobytes()

    def chunk(kind, body):
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")


def pfm_1ch(depth):
    """A one-channel little-endian PFM of an H x W array (rows bottom to top on disk)."""
    h, w = depth.shape
    return f"Pf\n{w} {h}\n-1\n".encode("ascii") + np.ascontiguousarray(np.flipud(depth), dtype="<f4").tobytes()


def _num(x):
    """Shortest round-trip text of a float (float32 inputs keep their exact value)."""
    x = float(x)
    return repr(0.0 if x == 0 else x)


def cam_txt(extrinsic, intrinsic, depth_min, depth_max):
    rows = ["extrinsic"]
    rows += [" ".join(_num(v) for v in row) for row in extrinsic]
    rows += ["", "intrinsic"]
    rows += [" ".join(_num(v) for v in row) for row in intrinsic]
    rows += ["", f"{_num(depth_min)} {_num(depth_max)}", ""]
    return "\n".join(rows).encode("ascii")


def pair_txt(ref, sources):
    n = len(sources)
    line = " ".join([str(n)] + [f"{s} {n - r}" for r, s in enumerate(sources)])
    return f"1\n{ref}\n{line}\n".encode("ascii")


# --- samples -------------------------------------------------------------------------------------------------------


def _array(value, what, where):
    """A NumPy float64 copy of an array-like (NumPy or torch), or an error naming it."""
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    try:
        return np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ExportError(f"{where}: `{what}` is not a numeric array ({e})") from e


def scene_name(sample, index):
    name = sample.get("_name")
    if not isinstance(name, str) or not name.strip():
        return f"sample{index:04d}"
    name = re.sub(r"[^A-Za-z0-9._-]", "_", name.strip())
    return name if not name.startswith(".") else "_" + name[1:]


def source_order(num_views, key, order):
    others = [i for i in range(num_views) if i != key]
    if order == "nearest":
        return sorted(others, key=lambda i: abs(i - key))
    if order == "list":
        return others
    raise ExportError(f"--source-order {order!r}: expected one of {', '.join(SOURCE_ORDERS)}")


def check_sample(sample, where):
    """The sample's views as NumPy arrays, validated: (images HxWx3 uint8, poses, intrinsics, key, depth, range)."""
    if not isinstance(sample, dict):
        raise ExportError(f"{where}: a sample is a dict (rmvd's `dataset[i]`), found {type(sample).__name__}")
    for key in ("images", "poses", "intrinsics", "depth"):
        if key not in sample:
            raise ExportError(f"{where}: no `{key}` (keys: {', '.join(sorted(map(str, sample)))})")
    images, poses, intrinsics = sample["images"], sample["poses"], sample["intrinsics"]
    for key, value in (("images", images), ("poses", poses), ("intrinsics", intrinsics)):
        if not isinstance(value, (list, tuple)):
            raise ExportError(f"{where}: `{key}` is a list with one entry per view, found {type(value).__name__}")
    n = len(images)
    if len(poses) != n or len(intrinsics) != n:
        raise ExportError(
            f"{where}: {n} images, {len(poses)} poses and {len(intrinsics)} intrinsics: one of each per view"
        )
    if n < 2:
        raise ExportError(f"{where}: {n} view(s): multi-view stereo needs the key view and at least one source")
    key = sample.get("keyview_idx", 0)  # rmvd's own default (_preprocess_sample)
    key = key.item() if hasattr(key, "item") else key
    if isinstance(key, bool) or not isinstance(key, (int, np.integer)) or not 0 <= key < n:
        raise ExportError(f"{where}: keyview_idx {key!r} is not a view index 0..{n - 1}")
    key = int(key)
    rgbs, exts, ks = [], [], []
    for v in range(n):
        at = f"{where}, view {v}"
        img = _array(images[v], "images", at)
        if img.ndim == 4 and img.shape[0] == 1:
            raise ExportError(
                f"{at}: image {img.shape} has a batch dimension: export dataset[i], not to_torch/loader batches"
            )
        if img.ndim != 3 or img.shape[0] != 3 or img.shape[1] < 1 or img.shape[2] < 1:
            raise ExportError(f"{at}: image shape {img.shape}, expected (3, H, W)")
        if not np.isfinite(img).all():
            raise ExportError(f"{at}: image holds values that are not finite")
        lo, hi = float(img.min()), float(img.max())
        if lo < -0.5 or hi > 255.5:
            raise ExportError(f"{at}: image values {lo:g} .. {hi:g}, expected 0 .. 255")
        if 0.0 < hi <= 1.5:  # a 0 .. 255 image this dark is all but black; a 0 .. 1 one is a wrong convention
            raise ExportError(f"{at}: image values {lo:g} .. {hi:g} look like 0 .. 1: rmvd images are 0 .. 255")
        rgbs.append(np.clip(np.rint(img), 0, 255).astype(np.uint8).transpose(1, 2, 0).copy())
        pose = _array(poses[v], "poses", at)
        if pose.shape != (4, 4) or not np.isfinite(pose).all():
            raise ExportError(f"{at}: pose {pose.shape}, expected a finite 4 x 4 matrix")
        if not np.allclose(pose[3], [0, 0, 0, 1], atol=1e-6):
            raise ExportError(f"{at}: pose's last row {pose[3].tolist()}, expected [0, 0, 0, 1]")
        r = pose[:3, :3]
        if not np.allclose(r.T @ r, np.eye(3), atol=1e-4) or np.linalg.det(r) < 0:
            raise ExportError(f"{at}: pose's 3 x 3 block is not a rotation: {r.tolist()}")
        exts.append(pose)
        k = _array(intrinsics[v], "intrinsics", at)
        if k.shape != (3, 3) or not np.isfinite(k).all():
            raise ExportError(f"{at}: intrinsics {k.shape}, expected a finite 3 x 3 matrix")
        if not np.allclose(k[2], [0, 0, 1], atol=1e-6) or k[1, 0] != 0 or k[0, 0] <= 0 or k[1, 1] <= 0:
            raise ExportError(
                f"{at}: intrinsics {k.tolist()}, expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]], fx, fy > 0"
            )
        ks.append(k)
    depth = _array(sample["depth"], "depth", where)
    shape = depth.shape
    if depth.ndim == 3 and depth.shape[0] == 1:
        depth = depth[0]
    h, w = rgbs[key].shape[:2]
    if depth.shape != (h, w):
        raise ExportError(f"{where}: depth of shape {shape} does not match key view {key}'s image (1, {h}, {w})")
    with np.errstate(invalid="ignore"):
        depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0)
    if "depth_range" in sample and sample["depth_range"] is not None:
        rng = _array(sample["depth_range"], "depth_range", where).reshape(-1)
        if rng.shape != (2,):
            raise ExportError(f"{where}: depth_range {sample['depth_range']!r}, expected (min, max)")
        dmin, dmax = float(rng[0]), float(rng[1])
    else:  # rmvd.utils.compute_depth_range
        valid = depth[depth > 0]
        dmin, dmax = (float(valid.min()), float(valid.max())) if valid.size else (0.1, 100.0)
    if not (np.isfinite(dmin) and np.isfinite(dmax) and 0 < dmin < dmax):
        raise ExportError(f"{where}: depth range {dmin!r} .. {dmax!r}: needs 0 < min < max")
    return rgbs, exts, ks, key, depth, (dmin, dmax)


def scene_files(sample, where, scale=1.0, order="nearest"):
    """The files of one scene, {relative path: bytes}, and its description for robustmvd.json."""
    rgbs, exts, ks, key, depth, (dmin, dmax) = check_sample(sample, where)
    files = {}
    for v, (rgb, ext, k) in enumerate(zip(rgbs, exts, ks)):
        e = ext.copy()
        e[:3, 3] *= scale
        files[f"images/{v:08d}.png"] = png_rgb8(rgb)
        files[f"cams/{v:08d}_cam.txt"] = cam_txt(e, k, dmin * scale, dmax * scale)
    sources = source_order(len(rgbs), key, order)
    files["pair.txt"] = pair_txt(key, sources)
    files[f"depths/{key:08d}.pfm"] = pfm_1ch((depth * scale).astype(np.float32))
    info = {
        "key_view": key,
        "sources": sources,
        "views": len(rgbs),
        "depth_range": [dmin * scale, dmax * scale],
        "gt_pixels": int((depth > 0).sum()),
    }
    return files, info


# --- output folder -------------------------------------------------------------------------------------------------


def _read_json(path):
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except (OSError, ValueError) as e:
        raise ExportError(f"{path}: unreadable ({e})") from e


def prepare_root(out, dataset):
    """Checks the output root; returns the earlier export's record (or a new one)."""
    marker = os.path.join(out, EXPORT_MARKER)
    if os.path.exists(out) and not os.path.isdir(out):
        raise ExportError(f"{out}: exists and is not a folder")
    # Hidden .partial-PID folders are an interrupted export's (not scenes: no pair.txt at their top level).
    if os.path.isdir(out) and [e for e in os.listdir(out) if not re.fullmatch(r"\.partial-\d+", e)]:
        if not os.path.isfile(marker):
            raise ExportError(
                f"{out}: not empty and not an export of this tool (no {EXPORT_MARKER}): refusing to write into it"
            )
        record = _read_json(marker)
        if record.get("dataset") != dataset:
            raise ExportError(f"{out}: holds an export of {record.get('dataset')!r}, not {dataset!r}")
        return record
    os.makedirs(out, exist_ok=True)
    return {"dataset": dataset, "scenes": {}}


def export_samples(samples, out, *, dataset, scale=1.0, order="nearest", overwrite=False, settings=None, names=None,
                   log=None):
    """Writes each sample of `samples` (an iterable of (index, sample dict) pairs or of sample dicts) as a scene
    under `out`; `names` may map a sample index to its scene name (default: `scene_name`). Returns the scene names
    in order."""
    if not (np.isfinite(scale) and scale > 0):
        raise ExportError(f"--scale {scale!r}: needs a positive number")
    if order not in SOURCE_ORDERS:
        raise ExportError(f"--source-order {order!r}: expected one of {', '.join(SOURCE_ORDERS)}")
    out = os.path.abspath(out)
    record = prepare_root(out, dataset)
    for key, value in (("scale", scale), ("source_order", order)):
        if record.get(key, value) != value:
            raise ExportError(f"{out}: the earlier export used {key} {record[key]!r}, this one {value!r}")
    record.update({"scale": scale, "source_order": order, **(settings or {})})
    partial = os.path.join(out, f".partial-{os.getpid()}")
    written = []
    try:
        for position, item in enumerate(samples):
            index, sample = item if isinstance(item, tuple) else (position, item)
            if names and index in names:
                name = names[index]
            else:
                name = scene_name(sample, index) if isinstance(sample, dict) else f"sample{index:04d}"
            where = f"{dataset} sample {index}"
            if isinstance(sample, dict) and "_name" in sample:
                where += f" ({sample['_name']})"
            if name in written:
                raise ExportError(f"{where}: scene name {name!r} is already taken by an earlier sample of this export")
            files, info = scene_files(sample, where, scale, order)
            info = {"dataset": dataset, "sample_index": index, "sample_name": sample.get("_name"), **info}
            if sample.get("_image_paths"):
                info["image_paths"] = sample["_image_paths"]
            files[SCENE_MARKER] = (json.dumps(info, indent=2) + "\n").encode("utf-8")
            final = os.path.join(out, name)
            if os.path.lexists(final):
                if not os.path.isfile(os.path.join(final, SCENE_MARKER)):
                    raise ExportError(
                        f"{final}: exists and is not a scene of this tool (no {SCENE_MARKER}): left as it is"
                    )
                if not overwrite:
                    raise ExportError(f"{final}: exists (an earlier export); --overwrite replaces it")
            tmp = os.path.join(partial, name)
            for rel, data in files.items():
                path = os.path.join(tmp, rel)
                os.makedirs(os.path.dirname(path), exist_ok=True)
                try:
                    with open(path, "wb") as f:
                        f.write(data)
                except OSError as e:
                    raise ExportError(f"{path}: cannot write ({e.strerror or e})") from e
            if os.path.lexists(final):
                old = os.path.join(partial, f"{name}.old")
                os.rename(final, old)
                os.rename(tmp, final)
                shutil.rmtree(old)
            else:
                os.rename(tmp, final)
            written.append(name)
            record["scenes"][name] = index
            if log:
                log(f"{name}: key view {info['key_view']}, sources {info['sources']}, "
                    f"depth {info['depth_range'][0]:g} .. {info['depth_range'][1]:g}")
    finally:
        shutil.rmtree(partial, ignore_errors=True)
        if written:
            names = sorted(record["scenes"], key=lambda s: (record["scenes"][s], s))
            _write_atomic(os.path.join(out, SCENE_LIST), "".join(f"{s}\n" for s in names).encode("utf-8"))
            _write_atomic(os.path.join(out, EXPORT_MARKER), (json.dumps(record, indent=2) + "\n").encode("utf-8"))
    return written


# --- RobustMVD -----------------------------------------------------------------------------------------------------


def import_rmvd(path):
    """`import rmvd` from the checkout at `path` (the folder that holds rmvd/)."""
    if not os.path.isfile(os.path.join(path, "rmvd", "__init__.py")):
        raise ExportError(
            f"{path}: no rmvd/__init__.py (--rmvd is the RobustMVD checkout, the folder that holds rmvd/)"
        )
    sys.path.insert(0, os.path.abspath(path))
    try:
        import torch

        if "torch._six" not in sys.modules:
            try:
                import torch._six  # noqa: F401  (torch < 2)
            except ImportError:
                six = types.ModuleType("torch._six")
                six.string_classes = (str, bytes)
                sys.modules["torch._six"] = six
                torch._six = six
        import rmvd
    except ImportError as e:
        raise ExportError(f"import rmvd from {path}: {e} (install rmvd's requirements into this Python)") from e
    return rmvd


def parse_indices(spec, count):
    out = []
    for part in spec.split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not m:
            raise ExportError(f"--samples {spec!r}: {part!r} is not an index or a range a-b")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        if hi < lo or hi >= count:
            raise ExportError(f"--samples {spec!r}: {part!r} is outside the dataset's 0..{count - 1}")
        out.extend(i for i in range(lo, hi + 1) if i not in out)
    return out


def rmvd_scene_names(dataset):
    """Sample index -> scene name; a name that several samples of the dataset share gets `_{index:04d}` appended
    (ScanNet's list repeats two), so that a sample's scene name does not depend on which samples are exported."""
    plain = {}
    for i in range(len(dataset)):
        sample = dataset.samples[dataset._allowed_indices[i]]
        plain[i] = scene_name({"_name": getattr(sample, "name", None)}, i)
    counts = {}
    for n in plain.values():
        counts[n] = counts.get(n, 0) + 1
    return {i: (n if counts[n] == 1 else f"{n}_{i:04d}") for i, n in plain.items()}


def rmvd_samples(dataset, indices):
    for i in indices:
        try:
            sample = dataset[i]
        except Exception as e:  # rmvd's loaders raise whatever their file readers raise
            raise ExportError(f"{dataset.name} sample {i}: rmvd could not load it from {dataset.root}: "
                              f"{type(e).__name__}: {e}") from e
        data = getattr(dataset.samples[dataset._allowed_indices[i]], "data", {})
        paths = [getattr(x, "path", None) for x in data.get("images", [])]
        if paths and all(isinstance(p, str) for p in paths):
            sample["_image_paths"] = paths  # recorded in robustmvd.json: which file each view id is
        yield i, sample


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rmvd", required=True, help="the RobustMVD checkout (holds rmvd/)")
    ap.add_argument("--dataset", required=True, help="rmvd dataset name, e.g. kitti.robustmvd.mvd")
    ap.add_argument("--out", required=True, help="output root of the scene layout")
    ap.add_argument("--data-root", help="the dataset's folder (default: rmvd/data/paths.toml)")
    ap.add_argument("--samples", help="sample indices to export, e.g. 0,5,10-19 (default: all)")
    ap.add_argument("--scale", type=float, default=1.0, help="factor on depths and translations (default 1: metres)")
    ap.add_argument("--source-order", choices=SOURCE_ORDERS, default="nearest")
    ap.add_argument("--overwrite", action="store_true", help="replace scenes an earlier export wrote")
    args = ap.parse_args(argv)
    try:
        rmvd = import_rmvd(args.rmvd)
        kwargs = {"root": args.data_root} if args.data_root else {}
        try:
            dataset = rmvd.create_dataset(args.dataset, verbose=False, **kwargs)
        except Exception as e:
            raise ExportError(f"rmvd.create_dataset({args.dataset!r}): {type(e).__name__}: {e}") from e
        if not hasattr(dataset, "samples"):
            raise ExportError(f"{args.dataset}: not a dataset of rmvd's registry")
        indices = parse_indices(args.samples, len(dataset)) if args.samples else list(range(len(dataset)))
        if dataset.root is None or not os.path.isdir(dataset.root):
            raise ExportError(f"{args.dataset}: data folder {dataset.root!r} does not exist (--data-root)")
        settings = {"rmvd": os.path.abspath(args.rmvd), "data_root": os.path.abspath(dataset.root)}
        written = export_samples(
            rmvd_samples(dataset, indices), args.out, dataset=args.dataset, scale=args.scale,
            order=args.source_order, overwrite=args.overwrite, settings=settings, names=rmvd_scene_names(dataset),
            log=lambda line: print(line, file=sys.stderr),
        )
    except ExportError as e:
        print(f"export_robustmvd: error: {e}", file=sys.stderr)
        return 1
    print(f"wrote {len(written)} scene(s) of {args.dataset} to {os.path.abspath(args.out)}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
