#!/usr/bin/env bash
# Our cascade next to the PyTorch peer (MonoMVSNet) on this machine, same thread count, each configuration in its own
# process (so its peak RSS, VmHWM, is its own), and one table of the ratios (ours / peer).
#
#   tools/bench_peer.sh --peer DIR [--threads 2] [--sizes 512x640[,HxW...]] [--quick] [--large] [--views 5]
#                       [--iters N] [--rounds N] [--modes infer,train] [--json FILE] [--ours BIN] [--build]
#                       [--peer-only]
#
#   --peer DIR     a checkout of JianfeiJ/MonoMVSNet (or env MONOMVSNET_DIR); imported at run time, never copied.
#                  Its weights (DIR/pre_trained_weights/depth_anything_v2_vits.pth, TEED_model.pth) are loaded only
#                  if present: random weights otherwise (timing and memory do not depend on them).
#   --threads N    torch.set_num_threads, OMP/MKL_NUM_THREADS and RAYON_NUM_THREADS alike (default 2).
#   --sizes LIST   input sizes, each timed for inference and for a training step (default 512x640).
#   --quick        --sizes 128x192 (a check in a few minutes, 3 timed runs unless --iters).
#   --large        also inference at 832x1152 (DTU's test size; slow).
#   --iters N      timed runs after one warm-up (default 1 at 512x640 and above, 3 below).
#   --rounds N     runs the whole set of configurations N times over, in order (default 1): each figure of the
#                  table is then the median over the rounds (a time ratio: the median of the rounds' own ratios, each
#                  taken between runs minutes apart), and every round's ratio is listed. On a shared machine whose
#                  speed drifts by tens of percent within minutes, one round is one draw.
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
# MVS baseline without Cost-Crafter and MDR), and full / row A, and Cost-Crafter's and MDR's share (what full adds to
# row A in a step against what it adds to inference, each round's own; `contributions_share` in the JSON). The peer's
# settings: tools/bench_peer_monomvsnet.py.
# Nothing else should run meanwhile (2 cores): the load average before each run is printed and kept in the JSON. On a
# busy machine the peer's OpenMP threads wait at every op for a descheduled thread: its small-size figures then swing
# by 10x or more (64x128 inference: 0.3 s to 12 s), the large sizes less.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD

PEER="${MONOMVSNET_DIR:-}" THREADS=2 SIZES=512x640 LARGE=0 VIEWS=5 ITERS="" MODES=infer,train JSON="" BUILD=0
PEER_ONLY=0 ROUNDS=1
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
        --rounds) ROUNDS="$2"; shift 2 ;;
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
case "$ROUNDS" in ''|*[!0-9]*|0) die "--rounds takes a number ≥ 1" ;; esac

export OMP_NUM_THREADS=$THREADS MKL_NUM_THREADS=$THREADS OPENBLAS_NUM_THREADS=$THREADS RAYON_NUM_THREADS=$THREADS
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
RUNS="$TMP/runs.tsv"   # config  side  variant  rc  load  output-file  round  command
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
    printf '%s\t%s\t%s\t%s\t%s\t%s\t%s\t%s\n' "$config" "$side" "$variant" "$rc" "$load" "$out" "$round" "$*" >> "$RUNS"
}

configs=()
IFS=, read -ra size_list <<< "$SIZES"
for size in "${size_list[@]}"; do
    case "$MODES" in *infer*) configs+=("infer $size") ;; esac
    case "$MODES" in *train*) configs+=("train $size") ;; esac
done
[ "$LARGE" = 1 ] && configs+=("infer 832x1152")
[ ${#configs[@]} -gt 0 ] || die "nothing to run (--sizes/--modes)"

for round in $(seq "$ROUNDS"); do
    [ "$ROUNDS" = 1 ] || echo "# round $round of $ROUNDS" >&2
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
done

PEER_COMMIT=$(git -C "$PEER" rev-parse --short HEAD 2>/dev/null || echo "(commit unknown: not a git checkout)")
COMMIT=$(git rev-parse --short HEAD)
CPU=$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//')
CPU=${CPU:-$(uname -m)}
# The CPU's family and model too: two CPUs of one name sum in other orders (gemm sizes its blocks from the caches).
FAMILY=$(grep -m1 '^cpu family' /proc/cpuinfo | cut -d: -f2 | tr -d ' ')
MODEL=$(grep -m1 '^model[[:space:]]*:' /proc/cpuinfo | cut -d: -f2 | tr -d ' ')
[ -n "$FAMILY" ] && CPU="$CPU (family $FAMILY, model $MODEL)"
python3 - "$RUNS" "$JSON" "$(nproc)" "$CPU" "$THREADS" "$COMMIT" "$(date -u '+%F %T UTC')" "$PEER_COMMIT" <<'EOF'
import json, re, sys

runs_file, json_file, nproc, cpu, threads, commit, date, peer_commit = sys.argv[1:]
GIB = 1024 ** 3
rows, configs = [], []
for line in open(runs_file):
    config, side, variant, rc, load, out, rnd, cmd = line.rstrip("\n").split("\t")
    text = open(out).read()
    r = dict(config=config, side=side, variant=variant, rc=int(rc), load_before=load, round=int(rnd), command=cmd)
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

rounds = sorted({r["round"] for r in rows})

def median(xs):
    xs = sorted(xs)
    return (xs[(len(xs) - 1) // 2] + xs[len(xs) // 2]) / 2 if xs else None

def one(config, side, variant, rnd):
    for r in rows:
        if (r["config"], r["side"], r["variant"], r["round"]) == (config, side, variant, rnd) and "seconds" in r:
            return r
    return None

def get(config, side, variant):
    """The median run over the rounds: its seconds and peak the medians of the rounds' figures."""
    found = [r for r in (one(config, side, variant, k) for k in rounds) if r]
    if not found:
        return None
    return dict(seconds=median([r["seconds"] for r in found]), peak_rss_bytes=median([r["peak_rss_bytes"] for r in found]),
                rounds=len(found))

def round_ratios(a, b, key, config):
    """(a / b) of each round where both ran: the ratios between runs minutes apart."""
    out = []
    for k in rounds:
        x, y = one(config, *a, k), one(config, *b, k)
        if x and y and y[key]:
            out.append(x[key] / y[key])
    return out

def cell(r):
    return f"{r['seconds']:.2f} s, {r['peak_rss_bytes'] / GIB:.2f} GiB" if r else "—"

def ratio(a, b, key, config):
    rs = round_ratios(a, b, key, config)
    return f"{median(rs):.2f}×" if rs else "—"

def label(config):
    mode, size, views = config.split()
    h, w = size.split("x")
    return f"{'inference' if mode == 'infer' else 'training step'} {h}×{w}, V = {views[2:]}"

torch_version = next((r["peer"]["torch_version"] for r in rows if "peer" in r), "?")
loads = [float(r["load_before"].split()[0]) for r in rows]
print(f"Machine: {nproc} cores, {cpu}; {threads} threads (torch, OMP, RAYON); commit {commit}; peer "
      f"MonoMVSNet {peer_commit}, torch {torch_version}; {date}; 1-min load average before the runs "
      f"{min(loads):.2f}–{max(loads):.2f}.\n")
PEER_RUN, FULL, ROW_A, RECOMPUTED = ("peer", "full"), ("ours", "full"), ("ours", "baseline"), ("ours", "full_recompute")
print("| config | peer s, GiB | ours s, GiB | time ratio (ours/peer) | memory ratio (ours/peer) |")
print("|---|---|---|---|---|")
summary = []
for c in configs:
    p, full, base, recomputed = (get(c, *k) for k in (PEER_RUN, FULL, ROW_A, RECOMPUTED))
    has_ours = any(r["config"] == c and r["side"] == "ours" for r in rows)
    lines = [("", full, FULL)]
    if recomputed:
        lines.append((", ours with run.mdr_recompute", recomputed, RECOMPUTED))
    if has_ours:
        lines.append((", ours row A", base, ROW_A))
    for suffix, r, key in lines:
        print(f"| {label(c)}{suffix} | {cell(p)} | {cell(r)} | {ratio(key, PEER_RUN, 'seconds', c)} | "
              f"{ratio(key, PEER_RUN, 'peak_rss_bytes', c)} |")
    med = lambda a, b, key: median(round_ratios(a, b, key, c))
    summary.append(dict(config=c, rounds=len(rounds),
                        peer=p and {k: p[k] for k in ("seconds", "peak_rss_bytes")},
                        ours_full=full and {k: full[k] for k in ("seconds", "peak_rss_bytes")},
                        ours_row_a=base and {k: base[k] for k in ("seconds", "peak_rss_bytes")},
                        ours_full_mdr_recompute=recomputed and {k: recomputed[k] for k in ("seconds", "peak_rss_bytes")},
                        time_ratio=med(FULL, PEER_RUN, "seconds"),
                        memory_ratio=med(FULL, PEER_RUN, "peak_rss_bytes"),
                        time_ratio_mdr_recompute=med(RECOMPUTED, PEER_RUN, "seconds"),
                        time_ratio_row_a=med(ROW_A, PEER_RUN, "seconds"),
                        time_ratio_by_round=dict(full=round_ratios(FULL, PEER_RUN, "seconds", c),
                                                 full_mdr_recompute=round_ratios(RECOMPUTED, PEER_RUN, "seconds", c),
                                                 row_a=round_ratios(ROW_A, PEER_RUN, "seconds", c)),
                        full_over_row_a_time=med(FULL, ROW_A, "seconds"),
                        full_over_row_a_memory=med(FULL, ROW_A, "peak_rss_bytes")))
if any(s["ours_row_a"] for s in summary):
    print("\n| config | ours full / row A, time | memory |")
    print("|---|---|---|")
    for s in summary:
        c = s["config"]
        print(f"| {label(c)} | {ratio(FULL, ROW_A, 'seconds', c)} | {ratio(FULL, ROW_A, 'peak_rss_bytes', c)} |")
# Cost-Crafter's and MDR's share: what the full network adds to row A in a training step, against what it adds to an
# inference forward of the same size (issue 30's goal: ≤ 3×), each round's own, then the median.
shares = []
for c in configs:
    if not c.startswith("train "):
        continue
    infer = "infer " + c[len("train "):]
    for variant, name in (("full", "one backward"), ("full_recompute", "run.mdr_recompute")):
        by_round = []
        for k in rounds:
            runs = [one(cfg, "ours", v, k) for cfg, v in ((c, variant), (c, "baseline"), (infer, "full"), (infer, "baseline"))]
            if all(runs) and runs[2]["seconds"] > runs[3]["seconds"]:
                step, inference = runs[0]["seconds"] - runs[1]["seconds"], runs[2]["seconds"] - runs[3]["seconds"]
                by_round.append(dict(round=k, step_s=step, inference_s=inference, ratio=step / inference))
        if by_round:
            shares.append(dict(config=c, variant=variant, name=name, by_round=by_round,
                               step_s=median([r["step_s"] for r in by_round]),
                               inference_s=median([r["inference_s"] for r in by_round]),
                               ratio=median([r["ratio"] for r in by_round])))
if shares:
    print("\n| Cost-Crafter + MDR (ours full − row A) | in an inference forward | in a training step | step / inference "
          "(rounds) |")
    print("|---|---|---|---|")
    for sh in shares:
        rs = ", ".join(f"{r['ratio']:.2f}" for r in sh["by_round"])
        print(f"| {label(sh['config'])}, {sh['name']} | {sh['inference_s']:.2f} s | {sh['step_s']:.2f} s | "
              f"{sh['ratio']:.2f}× ({rs}) |")
if len(rounds) > 1:
    print(f"\n{len(rounds)} rounds: each figure above is the median over them; the time ratios of each round:\n")
    for s in summary:
        for name, rs in s["time_ratio_by_round"].items():
            if rs:
                name = dict(full="ours full", full_mdr_recompute="ours with run.mdr_recompute", row_a="ours row A")[name]
                print(f"- {label(s['config'])}, {name}: " + ", ".join(f"{x:.2f}×" for x in rs))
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
                       results=summary, contributions_share=shares, runs=rows), f, indent=1)
EOF
exit $FAILED
