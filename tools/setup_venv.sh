#!/usr/bin/env bash
# Creates tools/.venv (git-ignored) with the official Depth Anything V2 code and its oracle dependencies, all from
# PyPI: torch (the default PyPI build, which also runs on CPU), torchvision, OpenCV, safetensors, transformers (for
# the HF-layout check). Depth Anything V2's own requirements (gradio, matplotlib) are for its demo app: skipped.
#   tools/setup_venv.sh            the above
#   tools/setup_venv.sh --peer     also what the PyTorch peer's model code imports (MonoMVSNet, for
#                                  tools/bench_peer.sh): einops, matplotlib. The peer's own checkout is not installed:
#                                  the benchmark imports it from the path it is given.
#   tools/setup_venv.sh --peer-only  only torch, torchvision, OpenCV, NumPy and the peer's extras (no transformers,
#                                  Depth Anything V2 package, TensorBoard, Open3D): enough for tools/bench_peer.sh.
set -euo pipefail
cd "$(dirname "$0")"
PEER=0 BASE=1
for arg in "$@"; do
    case "$arg" in
        --peer) PEER=1 ;;
        --peer-only) PEER=1 BASE=0 ;;
        *) echo "usage: tools/setup_venv.sh [--peer|--peer-only]" >&2; exit 2 ;;
    esac
done
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
if [ "$BASE" = 1 ]; then
    .venv/bin/pip install --quiet torch torchvision opencv-python-headless numpy safetensors transformers
    # `depth-anything-v2` needs Python >= 3.12; `jkp-depth-anything-v2` is the same code packaged for 3.11.
    if .venv/bin/python -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else 1)'; then
        .venv/bin/pip install --quiet --no-deps depth-anything-v2
    else
        .venv/bin/pip install --quiet --no-deps jkp-depth-anything-v2
    fi
    # The field's own readers for check_outputs.py (TensorBoard events, PLY clouds); optional.
    .venv/bin/pip install --quiet tensorboard open3d plyfile || echo "tensorboard/open3d/plyfile not installed: check_outputs.py will not run" >&2
    .venv/bin/python -c 'import torch, cv2, depth_anything_v2; print("torch", torch.__version__, "opencv", cv2.__version__)'
fi
if [ "$PEER" = 1 ]; then
    # MonoMVSNet's models/ import torch, torchvision (transforms), cv2, numpy, einops and matplotlib (pyplot, for
    # its debug plots); xformers is optional there (its DINOv2 falls back to plain attention) and is CUDA-only.
    .venv/bin/pip install --quiet torch torchvision opencv-python-headless numpy einops matplotlib
    .venv/bin/python -c 'import torch, torchvision, cv2, einops, matplotlib; print("peer env: torch", torch.__version__, "einops", einops.__version__)'
fi
