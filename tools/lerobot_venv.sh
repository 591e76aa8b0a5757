#!/usr/bin/env bash
# Build (once) a separate virtualenv holding LeRobot's own dataset reader, for the tests that load
# our exports with LeRobotDataset. It cannot live in the project's venv: its pins downgrade numpy,
# opencv and huggingface-hub and break transformers/diffusers.
#
#   tools/lerobot_venv.sh            -> prints the venv's folder (built when missing, cached after)
#
# LEROBOT_VENV: where (default .cache/lerobot-venv); PYTHON: the interpreter (default python3.11);
# a local CPU torch wheel is used when pip can find it (PIP_FIND_LINKS=folder), else PyPI's.
# What made the reader run on CPU: lerobot-dataset without its deps, its runtime deps by hand,
# torchcodec 0.13 (the CPU build; later ones want CUDA libraries) on PyAV's bundled FFmpeg, and a
# torchvision stub (see tests/interop/lerobot_reader.py).
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
VENV="${LEROBOT_VENV:-$ROOT/.cache/lerobot-venv}"
PY="${PYTHON:-python3.11}"
STAMP="$VENV/.built-lerobot-dataset-0.4.4"

# torchcodec links FFmpeg by its plain sonames (libavcodec.so.61, ...); PyAV's wheel bundles FFmpeg
# under hashed names (av.libs/libavcodec-<hash>.so.61.x). $VENV/ffmpeg-libs/ gives them the plain
# names; the tests put that folder on LD_LIBRARY_PATH.
link_ffmpeg() {
  local libs dest f base
  libs="$(ls -d "$VENV"/lib/python*/site-packages/av.libs | head -1)"
  dest="$VENV/ffmpeg-libs"
  mkdir -p "$dest"
  for f in "$libs"/lib{avutil,avcodec,avformat,avdevice,avfilter,swscale,swresample}-*.so.*; do
    base="$(basename "$f")"                                     # libavcodec-7ee0753d.so.61.19.101
    ln -sf "$f" "$dest/${base%%-*}.so.$(echo "${base#*.so.}" | cut -d. -f1)"   # libavcodec.so.61
  done
}

if [ -f "$STAMP" ]; then
  link_ffmpeg
  echo "$VENV"
  exit 0
fi
rm -rf "$VENV"  # a half-built venv from an interrupted run is rebuilt, never used
mkdir -p "$(dirname "$VENV")"
"$PY" -m venv "$VENV"
PIP=("$VENV/bin/python" -m pip install --quiet --disable-pip-version-check)
"${PIP[@]}" --no-deps "lerobot-dataset==0.4.4"
"${PIP[@]}" "torch==2.13.0" "numpy" "pyarrow" "datasets" "av<16" "deepdiff" "jsonlines" "termcolor" "pandas" \
  "huggingface-hub" "torchcodec==0.13.0" "pillow" "packaging"
link_ffmpeg
touch "$STAMP"
echo "$VENV"
