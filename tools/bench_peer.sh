#!/usr/bin/env bash
# Our cascade next to the PyTorch peer (MonoMVSNet) on this machine, same thread count, each configuration in its own
# process (so its peak RSS, VmHWM, is its own), and one table of the ratios (ours / peer).
#
#   tools/bench_peer.sh --peer DIR [--threads 2] [--sizes 512x640[,HxW...]] [--quick] [--large] [--views 5]
#                       [--iters N] [--modes infer,train] [--json FILE] [--ours BIN] [--build] [--peer-only]
#
#   --peer DIR     a checkout of JianfeiJ/MonoMVSNet (or env MONOMVSNET_DIR); imported at run time, never copied.
#                  Its weights (DIR/pre_trained_weights/depth_anything_v2_vits.pth, TEED_model.pth) are loaded only
#                  if present: random weights otherwise (timing and memory do not depend on them).
#   --threads N    torch.set_num_threads, OMP/MKL_NUM_THREADS and RAYON_NUM_THREADS alike (default 2).
#   --sizes LIST   input sizes, each timed for inference and for a training step (default 512x640).
#   --quick        --sizes 128x192 (a check in a few minutes, 3 timed runs unless --iters).
#   --large        also inference at 832x1152 (DTU's test size; slow).
#   --iters N      timed runs after one warm-up (default 1 at 512x640 and above, 3 below).
#   --modes LIST   infer, train or both (default infer,train).
#   --json FILE    also writes every figure, the commands and the machine as JSON.
#   --ours BIN     our bench_cascade (default $CARGO_TARGET_DIR/release/examples/bench_cascade,
#                  CARGO_TARGET_DIR defaulting to ~/.cache/m2depth-target); --build builds it first.
#   --peer-only    time the peer only (no Rust binary needed).
#
# Per size: inference = peer forward in torch.inference_mode() vs ours `bench_cascade flex H W V forward full`;
# training step = peer forward + its DTU loss + backward (model.train(), no optimizer step) vs ours `bench_cascade
# flex H W V backward full` (forward + backward, a loss on every stage) and `backward-recomputed full` (the same with
# run.mdr_recompute: MDR rebuilt per iteration in the backward pass); both also against our row A (`baseline`, the
# MVS baseline without Cost-Crafter and MDR), and full / row A. The peer's settings: tools/bench_peer_monomvsnet.py.
# Nothing else should run meanwhile (2 cores): the load average before each run is printed and kept in the JSON. On a
# busy machine the peer's OpenMP threads wait at every op for a descheduled thread: its small-size figures then swing
# by 10x or more (64x128 inference: 0.3 s to 12 s), the large sizes less.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD

PEER="${MONOMVSNET_DIR:-}" THREADS=2 SIZES=512x640 LARGE=0 VIEWS=5 ITERS="" MODES=infer,train JSON="" BUILD=0
PEER_ONLY=0
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/m2depth-target}"
OURS="$CARGO_TARGET_DIR/release/examples/bench_cascade"
PY="$ROOT/tools/.venv/bin/python"
usage() { sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//' >&2; exit 2; }
while [ $# -gt 0 ]; do
    case "$1" in
        --peer) PEER="$2"; shift 2 ;;
        --threads) THREADS="$2"; shift 2 ;;
        --sizes) SIZES="$2"; shift 2 ;;
        --quick) SIZES=128x192; shift ;;
        --large) LARGE=1; shift ;;
        --views) VIEWS="$2"; shift 2 ;;
        --iters) ITERS="$2"; shift 2 ;;
        --modes) MODES="$2"; shift 2 ;;
        --json) JSON="$2"; shift 2 ;;
        --ours) OURS="$2"; shift 2 ;;
        --build) BUILD=1; shift ;;
        --peer-only) PEER_ONLY=1; shift ;;
        -h|--help) usage ;;
        *) echo "bench_peer.sh: unknown argument $1" >&2; usage ;;
    esac
done

die() { echo "bench_peer.sh: $*" >&2; exit 2; }
[ -n "$PEER" ] || die "no peer checkout: pass --peer DIR or set MONOMVSNET_DIR (a checkout of JianfeiJ/MonoMVSNet)"
[ -f "$PEER/models/monomvsnet.py" ] || die "$PEER is not a MonoMVSNet checkout (no models/monomvsnet.py)"
PEER=$(cd "$PEER" && pwd)
[ -x "$PY" ] || die "no Python env at tools/.venv: run tools/setup_venv.sh --peer-only (or --peer)"
"$PY" -c 'import torch, torchvision, cv2, einops, matplotlib' 2>/dev/null \
    || die "tools/.venv lacks the peer's imports (torch, torchvision, cv2, einops, matplotlib): run tools/setup_venv.sh --peer-only"
if [ "$PEER_ONLY" = 0 ]; then
    if [ "$BUILD" = 1 ]; then cargo build --release -p model --example bench_cascade; fi
    [ -x "$OURS" ] || die "no $OURS: build it (cargo build --release -p model --example bench_cascade, or --build), pass --ours BIN, or use --peer-only"
fi
case "$THREADS" in ''|*[!0-9]*) die "--threads takes a number" ;; esac

export OMP_NUM_THREADS=$THREADS MKL_NUM_THREADS=$THREADS OPENBLAS_NUM_THREADS=$THREADS RAYON_NUM_THREADS=$THREADS
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
RUNS="$TMP/runs.tsv"   # config  side  variant  rc  load  output-file  command
: > "$RUNS"
n=0
FAILED=0

# run CONFIG SIDE VARIANT CMD...: runs one configuration in its own process, keeps its stdout and how it went.
run() {
    local config=$1 side=$2 variant=$3; shift 3
    n=$((n + 1))
    local out="$TMP/$n.out" load rc=0
    load=$(cut -d' ' -f1-3 /proc/loadavg)
    echo "\$ $*  # $(date +%T), load $load" >&2
    "$@" > "$out" 2> "$TMP/$n.err" || rc=$?
    if [ "$rc" != 0 ]; then
        FAILED=1
        echo "bench_peer.sh: exit status $rc; its last lines:" >&2
        tail -n 5 "$TMP/$n.err" >&2
    fi
    grep -v '^params ' "$out" >&2 || true
    printf '%s\t%s\t%s\t%s\t%s\t%s\t%s\n' "$config" "$side" "$variant" "$rc" "$load" "$out" "$*" >> "$RUNS"
}

configs=()
IFS=, read -ra size_list <<< "$SIZES"
for size in "${size_list[@]}"; do
    case "$MODES" in *infer*) configs+=("infer $size") ;; esac
    case "$MODES" in *train*) configs+=("train $size") ;; esac
done
[ "$LARGE" = 1 ] && configs+=("infer 832x1152")
[ ${#configs[@]} -gt 0 ] || die "nothing to run (--sizes/--modes)"

for c in "${configs[@]}"; do
    read -r mode size <<< "$c"
    h=${size%x*} w=${size#*x}
    [[ "$h" =~ ^[0-9]+$ && "$w" =~ ^[0-9]+$ ]] || die "bad size $size (HxW)"
    iters=$ITERS
    [ -n "$iters" ] || { if [ $((h * w)) -ge $((512 * 640)) ]; then iters=1; else iters=3; fi; }
    config="$mode ${h}x$w V=$VIEWS"
    run "$config" peer full "$PY" "$ROOT/tools/bench_peer_monomvsnet.py" --peer "$PEER" --mode "$mode" \
        --size "${h}x$w" --views "$VIEWS" --iters "$iters" --threads "$THREADS"
    if [ "$PEER_ONLY" = 0 ]; then
        ours_mode=forward; [ "$mode" = train ] && ours_mode=backward
        for variant in full baseline; do
            run "$config" ours "$variant" "$OURS" flex "$h" "$w" "$VIEWS" "$ours_mode" "$variant" "$iters"
        done
        if [ "$mode" = train ]; then
            run "$config" ours full_recompute "$OURS" flex "$h" "$w" "$VIEWS" backward-recomputed full "$iters"
        fi
    fi
done

PEER_COMMIT=$(git -C "$PEER" rev-parse --short HEAD 2>/dev/null || echo "(commit unknown: not a git checkout)")
COMMIT=$(git rev-parse --short HEAD)
CPU=$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//')
CPU=${CPU:-$(uname -m)}
python3 - "$RUNS" "$JSON" "$(nproc)" "$CPU" "$THREADS" "$COMMIT" "$(date -u '+%F %T UTC')" "$PEER_COMMIT" <<'EOF'
import json, re, sys

runs_file, json_file, nproc, cpu, threads, commit, date, peer_commit = sys.argv[1:]
GIB = 1024 ** 3
rows, configs = [], []
for line in open(runs_file):
    config, side, variant, rc, load, out, cmd = line.rstrip("\n").split("\t")
    text = open(out).read()
    r = dict(config=config, side=side, variant=variant, rc=int(rc), load_before=load, command=cmd)
    if side == "peer":
        lines = [l for l in text.splitlines() if l.startswith("{")]
        if lines:
            d = json.loads(lines[-1])
            r.update(seconds=d["seconds"], first_s=d["first_s"], peak_rss_bytes=d["peak_rss_bytes"], peer=d)
    else:
        m = dict(re.findall(r"(\w+)=(\S+)", " ".join(l for l in text.splitlines() if l.startswith("backend="))))
        if "mean_s" in m:
            r.update(seconds=float(m["mean_s"]), first_s=float(m["first_s"]),
                     peak_rss_bytes=int(float(m["peak_rss_mib"]) * 1024 * 1024), ours=m)
    rows.append(r)
    if config not in configs:
        configs.append(config)

def get(config, side, variant):
    for r in rows:
        if r["config"] == config and r["side"] == side and r["variant"] == variant and "seconds" in r:
            return r
    return None

def cell(r):
    return f"{r['seconds']:.2f} s, {r['peak_rss_bytes'] / GIB:.2f} GiB" if r else "—"

def ratio(a, b, key):
    return f"{a[key] / b[key]:.2f}×" if a and b and b[key] else "—"

def label(config):
    mode, size, views = config.split()
    h, w = size.split("x")
    return f"{'inference' if mode == 'infer' else 'training step'} {h}×{w}, V = {views[2:]}"

torch_version = next((r["peer"]["torch_version"] for r in rows if "peer" in r), "?")
loads = [float(r["load_before"].split()[0]) for r in rows]
print(f"Machine: {nproc} cores, {cpu}; {threads} threads (torch, OMP, RAYON); commit {commit}; peer "
      f"MonoMVSNet {peer_commit}, torch {torch_version}; {date}; 1-min load average before the runs "
      f"{min(loads):.2f}–{max(loads):.2f}.\n")
print("| config | peer s, GiB | ours s, GiB | time ratio (ours/peer) | memory ratio (ours/peer) |")
print("|---|---|---|---|---|")
summary = []
for c in configs:
    p, full, base = get(c, "peer", "full"), get(c, "ours", "full"), get(c, "ours", "baseline")
    recomputed = get(c, "ours", "full_recompute")
    has_ours = any(r["config"] == c and r["side"] == "ours" for r in rows)
    print(f"| {label(c)} | {cell(p)} | {cell(full)} | {ratio(full, p, 'seconds')} | {ratio(full, p, 'peak_rss_bytes')} |")
    if recomputed:
        print(f"| {label(c)}, ours with run.mdr_recompute | {cell(p)} | {cell(recomputed)} | "
              f"{ratio(recomputed, p, 'seconds')} | {ratio(recomputed, p, 'peak_rss_bytes')} |")
    if has_ours:
        print(f"| {label(c)}, ours row A | {cell(p)} | {cell(base)} | {ratio(base, p, 'seconds')} | "
              f"{ratio(base, p, 'peak_rss_bytes')} |")
    summary.append(dict(config=c, peer=p and {k: p[k] for k in ("seconds", "peak_rss_bytes")},
                        ours_full=full and {k: full[k] for k in ("seconds", "peak_rss_bytes")},
                        ours_row_a=base and {k: base[k] for k in ("seconds", "peak_rss_bytes")},
                        ours_full_mdr_recompute=recomputed and {k: recomputed[k] for k in ("seconds", "peak_rss_bytes")},
                        time_ratio=full and p and full["seconds"] / p["seconds"],
                        memory_ratio=full and p and full["peak_rss_bytes"] / p["peak_rss_bytes"],
                        full_over_row_a_time=full and base and full["seconds"] / base["seconds"],
                        full_over_row_a_memory=full and base and full["peak_rss_bytes"] / base["peak_rss_bytes"]))
if any(s["ours_row_a"] for s in summary):
    print("\n| config | ours full / row A, time | memory |")
    print("|---|---|---|")
    for s in summary:
        full, base = get(s["config"], "ours", "full"), get(s["config"], "ours", "baseline")
        print(f"| {label(s['config'])} | {ratio(full, base, 'seconds')} | {ratio(full, base, 'peak_rss_bytes')} |")
base = [r["peer"].get("rss_after_import_bytes") for r in rows if "peer" in r]
base = [b for b in base if b]
if base:
    print(f"\nThe peer's peaks include {min(base) / GIB:.2f} GiB resident once torch and its code are imported "
          "(before the model is built); ours are the whole process's peak likewise.")
failed = [r for r in rows if r["rc"] != 0 or "seconds" not in r]
if failed:
    print("\nFailed: " + "; ".join(f"{r['config']} {r['side']} {r['variant']} (exit {r['rc']})" for r in failed))
if json_file:
    with open(json_file, "w") as f:
        json.dump(dict(machine=dict(nproc=int(nproc), cpu=cpu), threads=int(threads), commit=commit, date=date,
                       peer=dict(name="MonoMVSNet", commit=peer_commit, torch_version=torch_version),
                       results=summary, runs=rows), f, indent=1)
EOF
exit $FAILED
