#!/usr/bin/env bash
# The GPU check of issue 12, for a machine with an NVIDIA GPU and no Rust toolchain or network: it runs release
# binaries built on a CPU machine. Steps (each its own process, each under its own time limit):
#   1. the wgpu adapter (must be a GPU, not a software one such as lavapipe);
#   2. wgpu-vs-flex parity of the full network (random weights, 128x192, V = 3);
#   3. inference at 832x1152, V = 5 (s/sample; GPU memory sampled with nvidia-smi);
#   4. one training step at 512x640, V = 5 (s; GPU memory), and one with run.mdr_recompute (MDR rebuilt per
#      iteration in the backward pass).
# Writes one JSON file and prints it. Budget: about 8 minutes on one H100.
#
#   tools/gpu_check.sh [--bin DIR] [--out FILE] [--quick] [--allow-software]
#
# --bin: where `gpu_check` is (default: $CARGO_TARGET_DIR/release/examples, built by
#        `cargo build --release -p model --example gpu_check`);
# --quick: small sizes everywhere (to try the script on a CPU machine with lavapipe and --allow-software);
# Vulkan: if the system has no libvulkan.so.1, the script uses one unpacked from Debian's libvulkan1 package under
#        .gl/ (see the device notes in docs/BENCHMARKS.md), and NVIDIA's ICD where the driver installed it.
set -uo pipefail
cd "$(dirname "$0")/.."

BIN="${CARGO_TARGET_DIR:-$HOME/.cache/m2depth-target}/release/examples"
OUT=gpu_check.json
QUICK=0
ALLOW_SOFTWARE=()
while [ $# -gt 0 ]; do
  case "$1" in
    --bin) BIN="$2"; shift 2 ;;
    --out) OUT="$2"; shift 2 ;;
    --quick) QUICK=1; shift ;;
    --allow-software) ALLOW_SOFTWARE=(--allow-software); shift ;;
    *) echo "gpu_check.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
CHECK="$BIN/gpu_check"
[ -x "$CHECK" ] || { echo "gpu_check.sh: $CHECK not found; build it with: cargo build --release -p model --example gpu_check" >&2; exit 2; }

# The Vulkan loader and NVIDIA's ICD.
if ! ldconfig -p 2>/dev/null | grep -q libvulkan.so.1; then
  if ls .gl/*.deb >/dev/null 2>&1; then
    for f in .gl/*.deb; do dpkg -x "$f" / ; done
    ldconfig
  fi
fi
for icd in /usr/share/vulkan/icd.d/nvidia_icd.json /etc/vulkan/icd.d/nvidia_icd.json /usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json; do
  if [ -f "$icd" ] && [ -z "${VK_DRIVER_FILES:-}" ] && [ ${#ALLOW_SOFTWARE[@]} -eq 0 ]; then export VK_DRIVER_FILES="$icd"; break; fi
done
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp/xdg-runtime-$(id -u)}"; mkdir -p -m 700 "$XDG_RUNTIME_DIR"

if [ $QUICK = 1 ]; then
  PARITY=(64 64 2); INFER=(64 64 2 1); TRAIN=(64 64 2 1)
else
  PARITY=(128 192 3); INFER=(832 1152 5 5); TRAIN=(512 640 5 3)
fi

GPU_NAME=""; SMI=""
if command -v nvidia-smi >/dev/null 2>&1; then
  SMI=nvidia-smi
  GPU_NAME=$(nvidia-smi --query-gpu=name,driver_version --format=csv,noheader 2>/dev/null | head -1)
fi

RESULTS=()
fail() { echo "gpu_check.sh: $*" >&2; write_json false; exit 1; }
write_json() {
  local ok=$1
  {
    printf '{"ok":%s,"commit":"%s","date":"%s","host":"%s","nvidia_smi":"%s","steps":[' "$ok" \
      "$(git rev-parse --short HEAD 2>/dev/null || echo unknown)" "$(date -u +%FT%TZ)" "$(hostname)" "$GPU_NAME"
    local IFS=,; printf '%s' "${RESULTS[*]}"; printf ']}\n'
  } > "$OUT"
  cat "$OUT"
}

# One step: its own process and time limit; GPU memory in use sampled every 100 ms while it runs (peak minus the
# level before it started). Appends the step's JSON (with gpu_peak_mib) to RESULTS.
step() {
  local limit=$1; shift
  local before=0 mem_log
  mem_log=$(mktemp)
  if [ -n "$SMI" ]; then
    before=$(nvidia-smi --query-gpu=memory.used --format=csv,noheader,nounits | head -1)
    nvidia-smi --query-gpu=memory.used --format=csv,noheader,nounits -lms 100 > "$mem_log" 2>/dev/null &
    local smi_pid=$!
  fi
  echo "== $(date +%T) $*" >&2
  local output status
  output=$(timeout "$limit" "$CHECK" "$@")
  status=$?
  [ -n "$SMI" ] && kill "$smi_pid" 2>/dev/null
  echo "$output" | grep -v '^{' >&2
  local json
  json=$(echo "$output" | grep '^{' | tail -1)
  if [ $status = 124 ]; then json="{\"step\":\"$1\",\"ok\":false,\"error\":\"timed out after ${limit} s\"}"; fi
  [ -n "$json" ] || json="{\"step\":\"$1\",\"ok\":false,\"error\":\"exit status $status, no result\"}"
  if [ -n "$SMI" ]; then
    local peak
    peak=$(sort -n "$mem_log" | tail -1)
    json="${json%\}},\"gpu_peak_mib\":$(( ${peak:-$before} - before ))}"
  fi
  rm -f "$mem_log"
  echo "$json" >&2
  RESULTS+=("$json")
  return $status
}

step 60 adapters "${ALLOW_SOFTWARE[@]}" || fail "no usable GPU adapter (see above)"
step 120 parity "${PARITY[@]}" || fail "parity failed"
# Limits: 60 + 120 + 120 + 90 + 90 s = 8 minutes at most.
step 120 infer "${INFER[@]}" || fail "inference failed"
step 90 train "${TRAIN[@]}" || fail "training step failed"
step 90 train-recomputed "${TRAIN[@]}" || fail "training step with run.mdr_recompute failed"
write_json true
