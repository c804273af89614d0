#!/usr/bin/env python3
"""An independent NumPy/SciPy implementation of the DTU point-cloud protocol, to cross-check `m2depth eval-cloud`.

    dtu_eval_reference.py make-scan --out DIR [--seed N]
        writes a synthetic scan in the official folder layout:
          DIR/Points/stl/stl001_total.ply   the GT ("STL") cloud: a bumpy sphere standing on a ground patch
          DIR/ObsMask/ObsMask1_10.mat       ObsMask (logical 3-D), BB (2x3 double), Res (1x1 double)
          DIR/ObsMask/Plane1.mat            P (4x1 double), P' [x y z 1]' > 0 above the ground
          DIR/clouds/scan1.ply              a reconstruction: noisy GT with a hole, outliers and the ground

    dtu_eval_reference.py score --dtu-root DIR --cloud PLY [--scan N] [--json OUT]
        scores a reconstruction by the official protocol (MATLAB PointCompareMain.m / MaxDistCP.m /
        ComputeStat_web.m, as DTUeval-python's eval.py runs them):
          1. greedy 0.2 mm thinning in index order (a kept point removes every later point within 0.2 mm);
          2. data_in: the thinned points with BB_min - patch <= p < BB_max + 2 patch on every axis (patch 60 mm);
          3. data_in_obs: the data_in points whose voxel is set in ObsMask. The voxel is MATLAB's
             round((p - BB_min) / Res + 1), 1-based, round = halves away from zero. For the indices that can be
             valid (q >= 0.5) that is floor(q + 0.5); it is computed here as floor(q) + (q - floor(q) >= 0.5),
             which is exact (q - floor(q) has no rounding error) where floor(q + 0.5) could round the sum.
             (DTUeval-python uses np.around, which rounds halves to even and is 0-based; the two differ only on
             exact ties.)
          4. accuracy: mean distance from data_in_obs to the nearest point of the whole STL cloud, < max_dist only;
          5. stl_above: the STL points with P' [x y z 1]' > 0;
          6. completeness: mean distance from stl_above to the nearest point of data_in, < max_dist only;
          7. overall = (accuracy + completeness) / 2.
        It also reports `accuracy_above_plane_gt`: step 4 against stl_above instead of the whole STL cloud
        (the error this cross-check guards against).

All lengths in mm. Point coordinates are float32 in the PLY files and widened to float64 for every computation.
"""

import argparse
import json
import os
import sys

import numpy as np
import scipy.io
from scipy.spatial import cKDTree

# --- PLY -----------------------------------------------------------------------------------------------------------


def write_ply(path, points):
    """Binary little-endian PLY with one vertex element of float x, y, z."""
    pts = np.ascontiguousarray(points, dtype="<f4")
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment dtu_eval_reference.py\n"
        f"element vertex {len(pts)}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    )
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(pts.tobytes())


_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def read_ply(path):
    """x, y, z of the vertices of a binary PLY whose first element is `vertex` with scalar properties only."""
    with open(path, "rb") as f:
        data = f.read()
    end = data.index(b"end_header") + len(b"end_header")
    end = data.index(b"\n", end) + 1
    lines = data[:end].decode("ascii").splitlines()
    fmt, count, props, in_vertex = None, None, [], False
    for line in lines:
        words = line.split()
        if not words:
            continue
        if words[0] == "format":
            fmt = words[1]
        elif words[0] == "element":
            if in_vertex:
                break  # later elements (faces) are not needed
            in_vertex = words[1] == "vertex"
            if in_vertex:
                count = int(words[2])
            else:
                raise ValueError(f"{path}: the first element must be `vertex`")
        elif words[0] == "property" and in_vertex:
            if words[1] == "list":
                raise ValueError(f"{path}: list property in `vertex`")
            props.append((words[2], _PLY_TYPES[words[1]]))
    order = {"binary_little_endian": "<", "binary_big_endian": ">"}.get(fmt)
    if order is None:
        raise ValueError(f"{path}: format {fmt} (only binary is read here)")
    dtype = np.dtype([(name, order + t) for name, t in props])
    v = np.frombuffer(data, dtype=dtype, count=count, offset=end)
    return np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float32)


# --- the synthetic scan --------------------------------------------------------------------------------------------


def fibonacci_sphere(n):
    """n nearly uniform unit directions."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def make_scan(out, seed):
    rng = np.random.default_rng(seed)
    spacing = 0.4
    # The object: a bumpy sphere (radius 30 mm, +-5 % bumps) whose lowest point is about 4 mm above the ground.
    radius, centre = 30.0, np.array([0.0, 0.0, 35.0])
    n_sphere = int(4.0 * np.pi * radius**2 / spacing**2)
    d = fibonacci_sphere(n_sphere)
    theta, phi = np.arccos(d[:, 2]), np.arctan2(d[:, 1], d[:, 0])
    r = radius * (1.0 + 0.05 * np.sin(5.0 * theta) * np.sin(4.0 * phi))
    sphere = centre + d * r[:, None]
    # The ground: a jittered grid on z = 0, x, y in [-50, 50], minus the disc under the sphere.
    g = np.arange(-50.0, 50.0 + 1e-9, spacing)
    gx, gy = np.meshgrid(g, g, indexing="ij")
    ground = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    ground[:, :2] += rng.uniform(-0.1, 0.1, size=(len(ground), 2))
    ground = ground[np.hypot(ground[:, 0], ground[:, 1]) > 10.0]
    stl = np.concatenate([sphere, ground]).astype(np.float32)
    write_ply(os.path.join(out, "Points", "stl", "stl001_total.ply"), stl)

    # The ground plane: slightly tilted, 2 mm above the ground patch at its centre; the whole patch is below it
    # (|0.01 x| + |0.005 y| <= 0.75 < 2) and the whole sphere above it.
    n = np.array([0.01, -0.005, 1.0])
    n /= np.linalg.norm(n)
    plane = np.array([n[0], n[1], n[2], -2.0 * n[2]])
    assert np.all(stl[len(sphere):] @ plane[:3] + plane[3] < 0) and np.all(sphere @ plane[:3] + plane[3] > 0)
    os.makedirs(os.path.join(out, "ObsMask"), exist_ok=True)
    scipy.io.savemat(os.path.join(out, "ObsMask", "Plane1.mat"), {"P": plane.reshape(4, 1)})

    # The observation mask: 4 mm voxels over a bounding box around the STL cloud, observed everywhere but a slab
    # of voxels 20 <= x < 32 mm.
    res = 4.0
    bb_min = np.floor(stl.min(axis=0)) - 2.0
    bb_max = np.ceil(stl.max(axis=0)) + 2.0
    dims = np.floor((bb_max - bb_min) / res).astype(int) + 1
    obs = np.ones(dims, dtype=bool)
    centres_x = bb_min[0] + res * np.arange(dims[0])
    obs[(centres_x >= 20.0) & (centres_x < 32.0), :, :] = False
    bb = np.stack([bb_min, bb_max])  # 2x3: row 1 the minimum corner, row 2 the maximum
    scipy.io.savemat(
        os.path.join(out, "ObsMask", "ObsMask1_10.mat"),
        {"ObsMask": obs, "BB": bb, "Res": np.array([[res]])},
        do_compression=True,
    )

    # The reconstruction: 70 % of the sphere points with 0.3 mm noise, minus a hole (a cap around +y), ...
    keep = rng.random(len(sphere)) < 0.7
    obj = sphere[keep] + rng.normal(0.0, 0.3, size=(keep.sum(), 3))
    cap = np.array([0.0, 1.0, 0.3]) / np.linalg.norm([0.0, 1.0, 0.3])
    obj = obj[((obj - centre) / radius) @ cap < 0.8]
    # ... the ground within 35 mm of the sphere's axis, 50 % of it, with the same noise (it is in the STL cloud,
    # so it is accurate; against the GT above the plane it would score the distance to the sphere), ...
    near = np.hypot(ground[:, 0], ground[:, 1]) < 35.0
    gnd = ground[near & (rng.random(len(ground)) < 0.5)]
    gnd = gnd + rng.normal(0.0, 0.3, size=gnd.shape)
    # ... outliers 2-15 mm off the sphere (inside the 20 mm cut), 25-45 mm off it (beyond the cut), and points
    # outside the bounding box grown by the 60 mm patch.
    def off_sphere(k, lo, hi):
        dirs = fibonacci_sphere(4 * k)[rng.choice(4 * k, size=k, replace=False)]
        return centre + dirs * (radius + rng.uniform(lo, hi, size=k))[:, None]

    near_out = off_sphere(600, 2.0, 15.0)
    far_out = off_sphere(300, 25.0, 45.0)
    outside = np.stack(
        [rng.uniform(bb_max[0] + 125.0, bb_max[0] + 200.0, 100), rng.uniform(-20, 20, 100), rng.uniform(0, 60, 100)],
        axis=1,
    )
    outside = np.concatenate([outside, bb_min - 61.0 - rng.uniform(0.0, 30.0, size=(100, 3))])
    cloud = np.concatenate([obj, gnd, near_out, far_out, outside])
    cloud = cloud[rng.permutation(len(cloud))].astype(np.float32)
    write_ply(os.path.join(out, "clouds", "scan1.ply"), cloud)
    print(f"{out}: STL {len(stl)} points ({len(sphere)} sphere, {len(ground)} ground), reconstruction {len(cloud)}, "
          f"ObsMask {tuple(int(k) for k in dims)} at {res} mm")


# --- the protocol --------------------------------------------------------------------------------------------------


def thin(points, radius):
    """Greedy minimum-distance thinning in index order; the kept indices, ascending."""
    if radius <= 0:
        return np.arange(len(points))
    neighbours = cKDTree(points).query_ball_point(points, radius)
    removed = np.zeros(len(points), dtype=bool)
    kept = []
    for i in range(len(points)):
        if removed[i]:
            continue
        kept.append(i)
        removed[neighbours[i]] = True
    return np.asarray(kept, dtype=np.int64)


def matlab_voxel(q):
    """MATLAB's round(q) for q >= 0 (halves away from zero), exactly; negative q give <= 0 (never valid)."""
    f = np.floor(q)
    return f + (q - f >= 0.5)


def mean_below(d, cap):
    d = d[d < cap]
    return float(d.mean()) if len(d) else None


def score(dtu_root, cloud_path, scan, downsample=0.2, max_dist=20.0, patch=60.0):
    stl = read_ply(os.path.join(dtu_root, "Points", "stl", f"stl{scan:03d}_total.ply")).astype(np.float64)
    mat = scipy.io.loadmat(os.path.join(dtu_root, "ObsMask", f"ObsMask{scan}_10.mat"))
    obs, bb, res = mat["ObsMask"].astype(bool), mat["BB"].astype(np.float64), float(mat["Res"].ravel()[0])
    plane = scipy.io.loadmat(os.path.join(dtu_root, "ObsMask", f"Plane{scan}.mat"))["P"].astype(np.float64).ravel()
    bb_min, bb_max = bb[0], bb[1]
    points = read_ply(cloud_path).astype(np.float64)

    # 1. thinning
    data = points[thin(points, downsample)]
    # 2. the crop to the bounding box grown by the patch
    inbound = np.all((data >= bb_min - patch) & (data < bb_max + 2.0 * patch), axis=1)
    data_in = data[inbound]
    # 3. the observation mask, 1-based MATLAB voxels
    v = matlab_voxel((data_in - bb_min) / res + 1.0)
    valid = np.all((v >= 1) & (v <= np.array(obs.shape)), axis=1)
    idx = (v[valid] - 1).astype(np.int64)
    in_obs = np.zeros(len(data_in), dtype=bool)
    in_obs[np.flatnonzero(valid)[obs[idx[:, 0], idx[:, 1], idx[:, 2]]]] = True
    data_in_obs = data_in[in_obs]
    # 4. accuracy against the whole STL cloud
    d_acc, _ = cKDTree(stl).query(data_in_obs)
    accuracy = mean_below(d_acc, max_dist)
    # 5. the STL points above the plane
    stl_above = stl[stl @ plane[:3] + plane[3] > 0]
    # 6. completeness: from them to the cropped reconstruction
    d_comp, _ = cKDTree(data_in).query(stl_above)
    completeness = mean_below(d_comp, max_dist)
    # 7. overall
    overall = None if accuracy is None or completeness is None else 0.5 * (accuracy + completeness)
    # The old error, for comparison: accuracy against the STL points above the plane only.
    d_old, _ = cKDTree(stl_above).query(data_in_obs)
    return {
        "accuracy": accuracy,
        "completeness": completeness,
        "overall": overall,
        "accuracy_above_plane_gt": mean_below(d_old, max_dist),
        "points": int(len(points)),
        "points_downsampled": int(len(data)),
        "points_in_bbox": int(len(data_in)),
        "points_in_mask": int(len(data_in_obs)),
        "gt_points": int(len(stl_above)),
        "gt_points_total": int(len(stl)),
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    mk = sub.add_parser("make-scan", help="write a synthetic DTU-layout scan")
    mk.add_argument("--out", required=True)
    mk.add_argument("--seed", type=int, default=0)
    sc = sub.add_parser("score", help="score a reconstruction by the DTU protocol")
    sc.add_argument("--dtu-root", required=True)
    sc.add_argument("--cloud", required=True)
    sc.add_argument("--scan", type=int, default=1)
    sc.add_argument("--downsample", type=float, default=0.2)
    sc.add_argument("--max-dist", type=float, default=20.0)
    sc.add_argument("--patch", type=float, default=60.0)
    sc.add_argument("--json")
    args = parser.parse_args(argv)
    if args.command == "make-scan":
        make_scan(args.out, args.seed)
    else:
        result = score(args.dtu_root, args.cloud, args.scan, args.downsample, args.max_dist, args.patch)
        text = json.dumps(result, indent=2)
        if args.json:
            with open(args.json, "w") as f:
                f.write(text + "\n")
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
