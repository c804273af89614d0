#!/usr/bin/env bash
# Kernel launches and device→host reads of one pass on wgpu (lavapipe here, any Vulkan adapter elsewhere), row A and
# the full network, inference forward and training step; next to the peer's operator count when --peer is given.
#
#   tools/count_wgpu.sh [--size 64x64] [--views 5] [--modes forward,backward] [--variants baseline,full]
#                       [--ours BIN] [--peer DIR] [--json FILE]
#
#   --size HxW     input size (default 64x64: the counts do not depend on it, and lavapipe on 2 cores takes minutes
#                  per full training pass even there).
#   --ours BIN     our bench_cascade (default $CARGO_TARGET_DIR/release/examples/bench_cascade).
#   --peer DIR     a MonoMVSNet checkout: also counts its aten operators for the same passes
#                  (tools/bench_peer_monomvsnet.py --count-ops, in tools/.venv).
#   --json FILE    also writes every count and the commands as JSON.
#
# Launches: cubecl's profiler logs one line per kernel it runs (CUBECL_DEBUG_OPTION=profile). Reads: a gdb
# breakpoint on cubecl's `WgpuServer::read`, which every device→host read of the wgpu runtime goes through. One pass
# is the count of a run with ITERS 2 minus that of a run with ITERS 1, so that the initialisation, the warm-up pass,
# the shader compilations and autotune's trial launches cancel. A benchmark's own reads are not in a pass: an
# inference pass reads its result once to make the device finish, which the difference keeps (1 per pass).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/m2depth-target}"
OURS="$CARGO_TARGET_DIR/release/examples/bench_cascade" SIZE=64x64 VIEWS=5 MODES=forward,backward
VARIANTS=baseline,full PEER="" JSON=""
usage() { sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//' >&2; exit 2; }
while [ $# -gt 0 ]; do
    case "$1" in
        --size) SIZE="$2"; shift 2 ;;
        --views) VIEWS="$2"; shift 2 ;;
        --modes) MODES="$2"; shift 2 ;;
        --variants) VARIANTS="$2"; shift 2 ;;
        --ours) OURS="$2"; shift 2 ;;
        --peer) PEER="$2"; shift 2 ;;
        --json) JSON="$2"; shift 2 ;;
        -h|--help) usage ;;
        *) echo "count_wgpu.sh: unknown argument $1" >&2; usage ;;
    esac
done
die() { echo "count_wgpu.sh: $*" >&2; exit 2; }
H=${SIZE%x*} W=${SIZE#*x}
[[ "$H" =~ ^[0-9]+$ && "$W" =~ ^[0-9]+$ ]] || die "bad size $SIZE (HxW)"
[ -x "$OURS" ] || die "no $OURS: cargo build --release -p model --example bench_cascade"
command -v gdb > /dev/null || die "gdb is needed to count the reads (apt-get install gdb)"
READ=$(nm -C "$OURS" | grep -E " t <cubecl_wgpu::compute::server::WgpuServer(<[^ ]*>)? as cubecl_runtime::server::base::Server>::read$" | head -n1 | cut -d' ' -f1)
[ -n "$READ" ] || die "$OURS has no symbol for WgpuServer::read (stripped?)"
if [ -n "$PEER" ]; then
    [ -f "$PEER/models/monomvsnet.py" ] || die "$PEER is not a MonoMVSNet checkout"
    [ -x tools/.venv/bin/python ] || die "no tools/.venv: run tools/setup_venv.sh --peer-only"
fi
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
ROWS="$TMP/rows.tsv"
: > "$ROWS"

# count MODE VARIANT ITERS: launches and reads of one bench_cascade run.
count() {
    local log="$TMP/$1-$2-$3.log" gdbout="$TMP/$1-$2-$3.gdb"
    echo "\$ bench_cascade wgpu $H $W $VIEWS $1 $2 $3  # $(date +%T)" >&2
    CUBECL_DEBUG_LOG="$log" CUBECL_DEBUG_OPTION=profile gdb -q -batch -nx -ex starti \
        -ex "break *(0x555555554000 + 0x$READ)" -ex "ignore 1 100000000" -ex continue -ex "info breakpoints" \
        --args "$OURS" wgpu "$H" "$W" "$VIEWS" "$1" "$2" "$3" > "$gdbout" 2>&1
    grep -q "exited normally" "$gdbout" || { tail -n 20 "$gdbout" >&2; die "bench_cascade $1 $2 $3 failed"; }
    local launches reads
    launches=$(grep -cE '^\| [0-9.]+(ns|µs|ms|s) +\| ' "$log" || true)
    reads=$(sed -n 's/.*breakpoint already hit \([0-9]*\) time.*/\1/p' "$gdbout")
    echo "${launches:-0} ${reads:-0}"
}

IFS=, read -ra modes <<< "$MODES"
IFS=, read -ra variants <<< "$VARIANTS"
for mode in "${modes[@]}"; do
    for variant in "${variants[@]}"; do
        read -r l1 r1 <<< "$(count "$mode" "$variant" 1)"
        read -r l2 r2 <<< "$(count "$mode" "$variant" 2)"
        printf '%s\t%s\t%s\t%s\n' "$mode" "$variant" $((l2 - l1)) $((r2 - r1)) >> "$ROWS"
    done
    if [ -n "$PEER" ]; then
        pmode=infer; [ "$mode" = backward ] && pmode=train
        echo "\$ bench_peer_monomvsnet.py --mode $pmode --size ${H}x$W --count-ops  # $(date +%T)" >&2
        tools/.venv/bin/python tools/bench_peer_monomvsnet.py --peer "$PEER" --mode "$pmode" --size "${H}x$W" \
            --views "$VIEWS" --iters 0 --count-ops > "$TMP/peer-$mode.out" 2> "$TMP/peer-$mode.err" \
            || { tail -n 5 "$TMP/peer-$mode.err" >&2; die "the peer's count failed"; }
        tools/.venv/bin/python - "$TMP/peer-$mode.out" "$mode" >> "$ROWS" <<'EOF'
import json, sys
d = json.loads([l for l in open(sys.argv[1]) if l.startswith("{")][-1])["ops"]
print(f"{sys.argv[2]}\tpeer\t{d['dispatched']}\t{d['host_reads']}\t{d['all']}")
EOF
    fi
done

python3 - "$ROWS" "$JSON" "$(git rev-parse --short HEAD)" "$SIZE" "$VIEWS" "$(date -u '+%F %T UTC')" <<'EOF'
import json, sys
rows_file, json_file, commit, size, views, date = sys.argv[1:]
rows = [l.rstrip("\n").split("\t") for l in open(rows_file)]
counts = {}
for r in rows:
    counts.setdefault(r[0], {})[r[1]] = dict(launches=int(r[2]), reads=int(r[3]), **({"all": int(r[4])} if len(r) > 4 else {}))
print(f"commit {commit}; wgpu, {size}, V = {views}; {date}\n")
print("| pass | ours row A: launches, reads | ours full: launches, reads | peer: operators dispatched (all), reads "
      "| row A / peer | full / peer |")
print("|---|---|---|---|---|---|")
for mode, c in counts.items():
    a, f, p = c.get("baseline"), c.get("full"), c.get("peer")
    cell = lambda x: f"{x['launches']}, {x['reads']}" if x else "—"
    pc = f"{p['launches']} ({p['all']}), {p['reads']}" if p else "—"
    ra = f"{a['launches'] / p['launches']:.2f}×" if a and p else "—"
    rf = f"{f['launches'] / p['launches']:.2f}×" if f and p else "—"
    name = "inference forward" if mode == "forward" else "training step" if mode == "backward" else mode
    print(f"| {name} | {cell(a)} | {cell(f)} | {pc} | {ra} | {rf} |")
if json_file:
    json.dump(dict(commit=commit, size=size, views=int(views), date=date, counts=counts), open(json_file, "w"), indent=1)
EOF
