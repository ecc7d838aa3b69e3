#!/usr/bin/env bash
# CUDA evidence on a borrowed GPU machine that has PyTorch but not warp-lang (the project's `device`
# tool). One call carries at most 64 MiB, and carried folders do not survive to the next call, so the
# wheels come in three ignored folders, each copied to a staging folder outside the tree on arrival:
#   .gpu1/  warp.so.xz.00, warp-clang.so.xz, warp_slim.tar.xz (warp's wheel without its two libraries)
#   .gpu2/  warp.so.xz.01; trimesh, libigl, tqdm; gsplat and its pure-python dependencies
#   .gpu3/  scikit-image, pillow, roma, smplx, lazy_loader
# Calls, back to back (the machine is given back after ~30 s idle):
#   1. carry .gpu1:  bash examples/benchmarks/cuda_session.sh stage .gpu1
#   2. carry .gpu2:  bash examples/benchmarks/cuda_session.sh stage .gpu2
#   3. carry .gpu3:  bash examples/benchmarks/cuda_session.sh stage .gpu3 setup tests bench_small
#   4. (nothing):    bash examples/benchmarks/cuda_session.sh bench_splat
# Results go to $OUT (the device tool fetches that folder back).
set -u
OUT=${OUT:-runs/cuda_session}
mkdir -p "$OUT"
ROOT=$PWD
STAGE=${STAGE:-/tmp/mcw_stage}
SITE=${SITE:-/tmp/mcw_site}
PKG=${PKG:-/tmp/mcw_pkg}
export PYTHONPATH=$PKG:$SITE${PYTHONPATH:+:$PYTHONPATH}
export PATH=$SITE/bin:$PATH
export PYTHONUNBUFFERED=1

stage() {  # stage FOLDER: copy a carried folder off the tree
    mkdir -p "$STAGE" && cp "$1"/* "$STAGE"/ && ls "$STAGE"
}

setup() {
    if [ ! -f "$SITE/warp/bin/warp.so" ]; then
        mkdir -p "$SITE"
        tar xJf "$STAGE"/warp_slim.tar.xz -C "$SITE"
        cat "$STAGE"/warp.so.xz.00 "$STAGE"/warp.so.xz.01 | xz -d > "$SITE/warp/bin/warp.so"
        xz -dc "$STAGE"/warp-clang.so.xz > "$SITE/warp/bin/warp-clang.so"
        python3 -m pip install -q --no-deps --no-index --no-compile --target "$SITE" "$STAGE"/*.whl
    fi
    # The package as it installs (kernels/ and training/ mapped into monocloth_warp), without pip.
    rm -rf "$PKG" && mkdir -p "$PKG/monocloth_warp"
    for entry in "$ROOT"/monocloth_warp/*; do ln -s "$entry" "$PKG/monocloth_warp/"; done
    ln -s "$ROOT/kernels" "$PKG/monocloth_warp/kernels"
    ln -s "$ROOT/training" "$PKG/monocloth_warp/training"
    python3 -c "import warp as wp; wp.init(); print('warp', wp.__version__, 'cuda', wp.is_cuda_available())"
}

tests() {
    # -P: the tree's own monocloth_warp/ (without kernels/) must not shadow the mapped package.
    python3 -P -m pytest -q -p no:cacheprovider tests/kernels tests/cloth -k cuda \
        --junitxml="$OUT/junit_cuda.xml" 2>&1 | tee "$OUT/pytest_cuda.txt" | tail -25
}

bench_small() {
    python3 examples/benchmarks/bench_lbs_graph.py --device cuda --out "$OUT/bench_lbs_graph_cuda.json" 2>&1 | tail -14
    python3 examples/benchmarks/bench_cloth.py --device cuda --out "$OUT/bench_cloth_cuda.json" 2>&1 | tail -12
}

bench_splat() {
    MAX_JOBS=${MAX_JOBS:-16} python3 examples/benchmarks/bench_splat.py --device cuda \
        --out "$OUT/bench_splat_cuda.json" 2>&1 | tee "$OUT/bench_splat_cuda.txt" | tail -30
}

while [ $# -gt 0 ]; do
    step=$1
    shift
    echo "=== $step"
    if [ "$step" = stage ]; then
        stage "$1"
        shift
    else
        "$step"
    fi
done
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv > "$OUT/gpu.txt" 2>&1 || true
