#!/usr/bin/env bash
# The GPU checks of the training loop and of `genad-model benchmark`, as one short script (about 5 minutes on an
# H100): the `official` preset's training and recurrent-inference samples/s and its fraction of the bf16 matmul
# peak measured in the same run, the data loader on real shards, and the whole loop on CUDA (train with bf16 on
# one process and through torchrun/nccl, predict, score).
#
#   benchmarks/gpu_check.sh prepare      # on a machine with the project's .venv and PyPI: fills .gpu/
#   benchmarks/gpu_check.sh run          # on the GPU machine, from the repository root, with .gpu/ beside it
#
# `prepare` writes .gpu/wheels (shapely, orjson, msgspec for CPython 3.12 on x86-64 Linux: a GPU image that has
# torch, numpy, pyarrow, opencv, scipy, click and tqdm but not these installs them from there, without network)
# and .gpu/shards (a 6-scene synthetic world, converted). `run` writes its numbers under $OUT (default .gpu/out):
# benchmark-*.json, score-*.json and the log. Settings: PYTHON (python3), DEVICE (cuda; `cpu` tries the script
# on a machine without a GPU, with amp off), PRESET (official: the benchmarked preset), BATCH (1: the official
# config's batch per GPU), WORKERS (8), STEPS (20 timed benchmark steps).
set -euo pipefail

here=$(cd "$(dirname "$0")/.." && pwd)
cd "$here"
GPU_DIR=.gpu
PYTHON=${PYTHON:-python3}

prepare() {
    local venv=.venv/bin
    [ -x "$venv/python" ] || { echo "gpu_check.sh prepare: no .venv here; run 'make install' first" >&2; exit 2; }
    mkdir -p "$GPU_DIR/wheels"
    local versions
    versions=$("$venv/python" - <<'PY'
from importlib.metadata import version
print(" ".join(f"{name}=={version(name)}" for name in ("shapely", "orjson", "msgspec")))
PY
)
    # shellcheck disable=SC2086
    "$venv/python" -m pip download --quiet --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
        --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
        -d "$GPU_DIR/wheels" $versions
    if [ ! -f "$GPU_DIR/shards/manifest.json" ]; then
        rm -rf "$GPU_DIR/nuscenes" "$GPU_DIR/shards"
        "$venv/genad-data" synth "$GPU_DIR/nuscenes" --scenes 6 --keyframes-per-scene 12 --image-size 320x180 \
            --version v1.0-mini --quiet
        "$venv/genad-data" convert "$GPU_DIR/nuscenes" "$GPU_DIR/shards" --version v1.0-mini
        rm -rf "$GPU_DIR/nuscenes"
    fi
    du -sh "$GPU_DIR"
    echo "prepared $GPU_DIR: carry it to the GPU machine (it is git-ignored) and run: benchmarks/gpu_check.sh run"
}

run() {
    local out=${OUT:-$GPU_DIR/out} device=${DEVICE:-cuda} workers=${WORKERS:-8} steps=${STEPS:-20}
    local preset=${PRESET:-official} batch=${BATCH:-1} amp=bf16 scratch
    [ "$device" = cuda ] || amp=off
    [ -f "$GPU_DIR/shards/manifest.json" ] || { echo "gpu_check.sh run: no $GPU_DIR/shards; run 'prepare' first" >&2; exit 2; }
    mkdir -p "$out"
    scratch=$(mktemp -d)
    if ! "$PYTHON" -c "import shapely, orjson, msgspec" 2>/dev/null; then
        "$PYTHON" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
            --target "$scratch/site" "$GPU_DIR"/wheels/*.whl
        export PYTHONPATH="$scratch/site"
    fi
    export PYTHONPATH="$here${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
    exec > >(tee "$out/gpu_check.log") 2>&1
    if [ "$device" = cuda ]; then nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv; fi
    "$PYTHON" -c "import torch, sys; print('python', sys.version.split()[0], 'torch', torch.__version__)"
    local model=("$PYTHON" -m cli.model)

    echo "== 1. $preset: training, recurrent inference, FLOP/s against the bf16 peak, loader alone ($workers workers)"
    "${model[@]}" benchmark --preset "$preset" --device "$device" --amp "$amp" --steps "$steps" --batch-size "$batch" \
        --shards "$GPU_DIR/shards" --workers "$workers" --json "$out/benchmark-$preset.json"
    echo "== 2. tiny: train 60 steps on the shards, predict the val split, score it"
    "${model[@]}" train "$GPU_DIR/shards" --out "$scratch/run" --device "$device" --amp "$amp" --steps 60 \
        --workers "$workers" --no-progress
    "${model[@]}" predict "$scratch/run/last.pt" "$GPU_DIR/shards" --out "$scratch/predictions.json" \
        --device "$device" --no-progress
    "$PYTHON" -m cli.eval score "$scratch/predictions.json" --json "$out/score-tiny.json"
    echo "== 3. tiny through torchrun (one process: nccl on cuda, gloo on cpu), 20 steps"
    "$PYTHON" -m torch.distributed.run --standalone --nproc_per_node 1 -m cli.model train "$GPU_DIR/shards" \
        --out "$scratch/run-ddp" --device "$device" --amp "$amp" --steps 20 --workers "$workers" --no-progress
    rm -rf "$scratch"
    echo "numbers in $out"
}

case "${1:-}" in
    prepare) prepare ;;
    run) run ;;
    *) echo "usage: benchmarks/gpu_check.sh prepare|run" >&2; exit 2 ;;
esac
