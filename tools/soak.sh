#!/usr/bin/env bash
# Soak test of resume: a recipe (default: the quickstart) trained once without interruption, then again killed
# with SIGKILL at KILLS random moments (random steps of the run, plus a random fraction of a few seconds; every
# other kill timed to land inside a checkpoint write: the moment the `.step-*.tmp-PID` folder appears) and resumed
# with `--resume` after each kill until it finishes. Passes when both
# runs end with the same held-out error (summary.json `final_val`) and the same final weights: the SHA-256 of every
# tensor's name, dtype, shape and bytes of the last checkpoint exported with `trainer export` (model.bpk itself
# differs between runs: burnpack stores each parameter's random id).
#
#   tools/soak.sh                                   # the quickstart, 5 kills (~6 quickstart runs of time)
#   tools/soak.sh --config my.toml --kills 3 --out /tmp/soak --seed 7
#
# Flags: --config FILE (default configs/quickstart.toml), --kills N (5), --out DIR (runs/soak), --seed S (the
# kill steps and delays; default: from the clock, printed). Needs cargo, python3, sha256sum. Run from the repository root.
set -euo pipefail

config=configs/quickstart.toml
kills=5
out=runs/soak
seed=$(date +%s)
while [[ $# -gt 0 ]]; do
    case "$1" in
        --config) config=$2; shift 2 ;;
        --kills) kills=$2; shift 2 ;;
        --out) out=$2; shift 2 ;;
        --seed) seed=$2; shift 2 ;;
        *) echo "soak.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done
echo "soak: config $config, $kills kills, seed $seed, runs in $out"

cargo build --release -p trainer >&2
target=${CARGO_TARGET_DIR:-target}
trainer="$target/release/trainer"
mkdir -p "$out"
out=$(cd "$out" && pwd)
abs_config=$(cd "$(dirname "$config")" && pwd)/$(basename "$config")

recipe() { # name -> recipe file extending the config with run.name and run.out_dir
    local file="$out/$1.toml"
    printf 'extends = "%s"\n[run]\nname = "%s"\nout_dir = "%s"\n[logging]\nprogress = "plain"\n' \
        "$abs_config" "$1" "$out" > "$file"
    echo "$file"
}

rm -rf "$out/soak-ref" "$out/soak-kill"
ref_recipe=$(recipe soak-ref)
kill_recipe=$(recipe soak-kill)

echo "soak: uninterrupted run"
t0=$(date +%s.%N)
"$trainer" --config "$ref_recipe" > "$out/soak-ref.log" 2>&1
t1=$(date +%s.%N)
ref_seconds=$(python3 -c "print(round($t1 - $t0, 1))")
echo "soak: uninterrupted run took $ref_seconds s"

run_dir="$out/soak-kill"
has_checkpoint() { compgen -G "$run_dir/checkpoints/step-*" > /dev/null; }
launch() { # starts the killed run (fresh, or resumed when it has a checkpoint) in the background
    if [[ -d "$run_dir" ]] && has_checkpoint; then
        "$trainer" --resume "$run_dir" >> "$out/soak-kill.log" 2>&1 &
    else
        rm -rf "$run_dir"
        "$trainer" --config "$kill_recipe" >> "$out/soak-kill.log" 2>&1 &
    fi
    pid=$!
}

: > "$out/soak-kill.log"
# The kill moments: KILLS distinct random steps of the run (sorted); kill k waits for its step in the log, then
# (odd k) a random 0-3 s more, or (even k) the next checkpoint write to begin, and kills inside it.
total_steps=$(python3 -c "import json; print(json.load(open('$out/soak-ref/summary.json'))['steps'])")
read -r -a targets <<< "$(python3 -c "import random; random.seed($seed); print(*sorted(random.sample(range(1, $total_steps), $kills)))")"
echo "soak: kill steps ${targets[*]} of $total_steps"
# The last step the current launch reported (its lines only: a resumed run starts below the previous kill).
last_step() { tail -n "+$((log_start + 1))" "$out/soak-kill.log" | grep -o '^step [0-9]*' | tail -1 | cut -d' ' -f2 || true; }
in_write=0
killed=0
for ((k = 1; k <= kills; k++)); do
    target=${targets[$((k - 1))]}
    log_start=$(wc -l < "$out/soak-kill.log")
    launch
    while kill -0 "$pid" 2> /dev/null && (($(last_step) + 0 < target)); do
        sleep 0.05
    done
    if ((k % 2 == 0)); then
        while kill -0 "$pid" 2> /dev/null && ! compgen -G "$run_dir/checkpoints/.step-*.tmp-*" > /dev/null; do
            sleep 0.01
        done
        mode="at step >= $target, inside a checkpoint write"
    else
        delay=$(python3 -c "import random; random.seed($seed + $k); print(round(random.uniform(0, 3), 2))")
        sleep "$delay"
        mode="at step >= $target + $delay s"
    fi
    if ! kill -0 "$pid" 2> /dev/null; then
        echo "soak: kill $k: the run had already finished; stopping the kills here"
        wait "$pid" || true
        break
    fi
    writing=$(compgen -G "$run_dir/checkpoints/.*.tmp-*" > /dev/null && echo yes || echo no)
    kill -9 "$pid"
    wait "$pid" 2> /dev/null || true
    killed=$((killed + 1))
    [[ $writing == yes ]] && in_write=$((in_write + 1))
    echo "soak: kill $k ($mode): SIGKILL at step $(last_step), checkpoint being written: $writing"
done
# Resume until the run finishes.
while [[ ! -f "$run_dir/summary.json" ]] || grep -q '"interrupted": true' "$run_dir/summary.json"; do
    launch
    wait "$pid"
done
echo "soak: killed $killed times ($in_write inside a checkpoint write), resumed after each"

"$trainer" export --run "$out/soak-ref" --out "$out/soak-ref.safetensors" > /dev/null
"$trainer" export --run "$run_dir" --out "$out/soak-kill.safetensors" > /dev/null
python3 - "$out/soak-ref" "$run_dir" "$ref_seconds" << 'EOF'
import hashlib, json, os, struct, sys
ref, killed, seconds = sys.argv[1], sys.argv[2], sys.argv[3]
def weights_sha(path):
    data = open(path, "rb").read()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8:8 + n])
    h = hashlib.sha256()
    for name in sorted(k for k in header if k != "__metadata__"):
        t = header[name]
        lo, hi = t["data_offsets"]
        h.update(f"{name} {t['dtype']} {t['shape']}\n".encode())
        h.update(data[8 + n + lo:8 + n + hi])
    return h.hexdigest()
def facts(run):
    s = json.load(open(os.path.join(run, "summary.json")))
    ckpt = s["checkpoint"]
    recorded = json.load(open(os.path.join(ckpt, "state.json")))["files"]["model.bpk"]["sha256"]
    actual = hashlib.sha256(open(os.path.join(ckpt, "model.bpk"), "rb").read()).hexdigest()
    assert recorded == actual, f"{ckpt}: model.bpk does not match its recorded checksum"
    return s["steps"], s["final_val"], weights_sha(run + ".safetensors")
a, b = facts(ref), facts(killed)
for name, (steps, val, sha) in (("uninterrupted", a), ("killed+resumed", b)):
    print(f"{name:>15}: {steps} steps, final absrel {val['absrel']:.6f} %, inlier_1.03 {val['inlier_1.03']:.4f} %, "
          f"mae {val['mae']:.6f}, weights sha256 {sha}")
print(f"uninterrupted run: {seconds} s")
same = a[0] == b[0] and a[1] == b[1] and a[2] == b[2]
print("soak: PASS (same held-out error, same final weights)" if same else "soak: FAIL (the runs differ)")
sys.exit(0 if same else 1)
EOF
