#!/usr/bin/env python3
"""Opens the project's outputs with the field's own readers: a run's TensorBoard events with TensorBoard's
EventAccumulator, and PLY clouds with Open3D and plyfile. A manual check (needs `pip install tensorboard open3d
plyfile`; Open3D also needs libusb-1.0-0 on Debian), not part of the test suite.

    tools/.venv/bin/python tools/check_outputs.py --run runs/quickstart --ply runs/quickstart/test/scan1.ply
"""

import argparse
import sys


def check_run(run_dir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(f"{run_dir}/tensorboard", size_guidance={"images": 0, "scalars": 0})
    ea.Reload()
    tags = ea.Tags()
    scalars, images = sorted(tags["scalars"]), sorted(tags["images"])
    if not scalars or not images:
        sys.exit(f"{run_dir}/tensorboard: TensorBoard finds {len(scalars)} scalar and {len(images)} image tags")
    for tag in images:
        last = ea.Images(tag)[-1]
        if not last.encoded_image_string.startswith(b"\x89PNG"):
            sys.exit(f"{run_dir}: image {tag} is not a PNG")
    print(f"{run_dir}/tensorboard: {len(scalars)} scalar tags, {len(images)} image tags, e.g. "
          f"{scalars[0]} has {len(ea.Scalars(scalars[0]))} points")


def check_ply(path):
    import numpy as np
    import open3d as o3d
    from plyfile import PlyData

    vertex = PlyData.read(path)["vertex"]
    cloud = o3d.io.read_point_cloud(path)
    if len(cloud.points) != len(vertex.data) or len(cloud.points) == 0:
        sys.exit(f"{path}: Open3D reads {len(cloud.points)} points, plyfile {len(vertex.data)}")
    if not cloud.has_colors():
        sys.exit(f"{path}: Open3D finds no colours")
    xyz = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1)
    if not np.allclose(np.asarray(cloud.points), xyz):
        sys.exit(f"{path}: Open3D and plyfile disagree on the coordinates")
    print(f"{path}: {len(cloud.points)} coloured points, Open3D and plyfile agree")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", action="append", default=[], help="a trainer run directory")
    ap.add_argument("--ply", action="append", default=[], help="a PLY written by m2depth fuse")
    args = ap.parse_args()
    for run in args.run:
        check_run(run)
    for ply in args.ply:
        check_ply(ply)


if __name__ == "__main__":
    main()
