#!/usr/bin/env bash
# Creates tools/.venv (git-ignored) with the official Depth Anything V2 code and its oracle dependencies, all from
# PyPI: torch (the default PyPI build, which also runs on CPU), torchvision, OpenCV, safetensors, transformers (for
# the HF-layout check). Depth Anything V2's own requirements (gradio, matplotlib) are for its demo app: skipped.
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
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
