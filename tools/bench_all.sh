#!/usr/bin/env bash
# Every benchmark the issues' notes report, one after another (nothing else should run meanwhile: 2 cores).
# Writes one log with each command, its output, wall time and the load average before it.
#   tools/bench_all.sh [LOG]     (default: bench-results/<date>.log)
set -uo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/m2depth-target}"
export RAYON_NUM_THREADS="${RAYON_NUM_THREADS:-2}"
LOG="${1:-bench-results/$(date +%F).log}"
mkdir -p "$(dirname "$LOG")"
R="$CARGO_TARGET_DIR/release"
cargo build --release -p model --examples && cargo build --release -p eval --examples && cargo build --release -p trainer || exit 1
run() {
  echo "\$ $*  # $(date +%T), load $(cut -d' ' -f1-3 /proc/loadavg)" | tee -a "$LOG"
  /usr/bin/time -f "wall %e s, user %U s, sys %S s, max RSS %M KB" "$@" 2>&1 | tee -a "$LOG"
}
echo "# $(date -u) $(nproc) cores, RAYON_NUM_THREADS=$RAYON_NUM_THREADS, $(git rev-parse --short HEAD)" | tee -a "$LOG"

# Issue 3: Depth Anything V2-Small (vits) forward, burn CPU backends and the official PyTorch code.
run "$R/examples/bench_dfm" --backend flex --sizes 518x518,392x518 --iters 3
run "$R/examples/bench_dfm" --backend ndarray --sizes 518x518,392x518 --iters 2
if [ -x tools/.venv/bin/python ]; then run tools/.venv/bin/python tools/bench_dav2_torch.py --threads 2 --iters 3; fi

# Issue 4: the cascade (row A = MVS baseline, and the full network), forward and forward+backward, V = 5.
for size in "128 192" "512 640"; do
  iters=3; [ "$size" = "512 640" ] && iters=1
  for variant in baseline full; do
    for mode in forward backward; do run "$R/examples/bench_cascade" flex $size 5 $mode $variant $iters; done
  done
done

# The same training step with burn's balanced gradient checkpointing (`run.gradient_checkpointing`).
run "$R/examples/bench_cascade" flex 512 640 5 backward-checkpointed full 1

# Issue 5: what Cost-Crafter and MDR (all stages, each stage) add to row A.
run "$R/examples/bench_contributions" flex 128 192 512 640 --views 5 --iters 1

# Issue 12: where the time goes (module by module, convolution GMAC/s) and the convolution shapes, burn's kernel
# next to the CPU lowering.
run "$R/examples/bench_modules" flex 512 640 5
run "$R/examples/bench_ops" flex 512 640

# Issue 7: inference per view (the `infer` loop) and fusion of 49 views.
SCENE=/tmp/bench49
[ -d $SCENE/scan1 ] || run "$R/trainer" synth --layout dtu-test --out $SCENE --views 49 --size 832x1152 --supersampling 1 --seed 3
W=(); [ -f tools/out/vits.pth ] && W=(--dfm-weights tools/out/vits.pth)
run "$R/examples/bench_infer" --root $SCENE --size 512x640 --views 5 --refs 2 "${W[@]}"
run "$R/examples/bench_infer" --root $SCENE --size 832x1152 --views 5 --refs 2 "${W[@]}"
mkdir -p /tmp/pred49/scan1 && rm -rf /tmp/pred49/scan1/depth /tmp/pred49/scan1/cams \
  && cp -r $SCENE/scan1/depths /tmp/pred49/scan1/depth && cp -r $SCENE/scan1/cams /tmp/pred49/scan1/
for method in dynamic geometric; do
  run "$R/m2depth" fuse --depths /tmp/pred49/scan1 --dataset dtu-test --root $SCENE --out /tmp/fused49.ply --method $method
done
rm -f /tmp/fused49.ply
echo "# done $(date +%T)" | tee -a "$LOG"
