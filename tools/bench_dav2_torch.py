#!/usr/bin/env python3
"""Forward time of the official Depth Anything V2-Small (`vits`, random weights) in PyTorch on the CPU, for
comparison with `cargo run --release -p eval --example bench_dfm`: same sizes, same input, same thread count.

Run: `tools/.venv/bin/python tools/bench_dav2_torch.py --threads 2 --sizes 518x518,392x518`.
"""

import argparse
import time

import numpy as np
import torch
from depth_anything_v2.dpt import DepthAnythingV2


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--sizes", default="518x518,392x518")
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--iters", type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = DepthAnythingV2(encoder="vits", features=64, out_channels=[48, 96, 192, 384]).eval()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, "
          f"{args.warmup} warm-up + {args.iters} timed runs")
    for size in args.sizes.split(","):
        h, w = (int(v) for v in size.split("x"))
        # The input bench_dfm uses: sin(0.05·x + 0.03·y + c)·1.5.
        c, y, x = np.meshgrid(np.arange(3), np.arange(h), np.arange(w), indexing="ij")
        inp = torch.from_numpy((np.sin(x * 0.05 + y * 0.03 + c) * 1.5).astype(np.float32))[None]
        times = []  # (total, encoder) per timed run; the split is the official forward's own two calls
        with torch.inference_mode():
            for run in range(args.warmup + args.iters):
                start = time.perf_counter()
                feats = model.pretrained.get_intermediate_layers(inp, [2, 5, 8, 11], return_class_token=True)
                encoder = time.perf_counter() - start
                torch.relu(model.depth_head(feats, h // 14, w // 14))
                if run >= args.warmup:
                    times.append((time.perf_counter() - start, encoder))
        times.sort()
        total, encoder = times[len(times) // 2]
        print(f"{h}x{w}: median {total * 1e3:.1f} ms (encoder {encoder * 1e3:.1f} ms, DPT head "
              f"{(total - encoder) * 1e3:.1f} ms), min {times[0][0] * 1e3:.1f} ms, max {times[-1][0] * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
