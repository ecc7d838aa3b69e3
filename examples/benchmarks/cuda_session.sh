#!/usr/bin/env bash
# CUDA evidence on a borrowed GPU machine that has PyTorch but not warp-lang (the project's `device`
# tool). The wheels arrive in ignored folders carried over several calls, because one call carries at
# most 64 MiB:
#   .whl1/  warp.so.xz.00, warp-clang.so.xz          (warp's two shared libraries, xz, split)
#   .whl2/  warp.so.xz.01, warp_slim.tar.xz          (the rest of warp's wheel, unpacked)
#   .whl3/  trimesh, libigl, tqdm wheels             (for the cloth tests)
#   .whl4/  gsplat and its pure-python dependencies  (the bench_splat comparison; JIT-built)
# Usage, in the last call:  bash examples/benchmarks/cuda_session.sh setup tests bench_small bench_splat
# Results go to $OUT (the device tool fetches that folder back).
set -u
OUT=${OUT:-runs/cuda_session}
mkdir -p "$OUT"
ROOT=$PWD
PKG=${PKG:-/tmp/mcw_pkg}
SITE=${SITE:-/tmp/mcw_site}   # outside the tree: the device tool re-syncs the tree each call
STAGE=${STAGE:-.whl1}        # where warp.so.xz.00 and warp-clang.so.xz are (copy them off the tree early)

setup() {
    if [ ! -f "$SITE/warp/bin/warp.so" ]; then
        mkdir -p "$SITE"
        tar xJf .whl2/warp_slim.tar.xz -C "$SITE"
        cat "$STAGE"/warp.so.xz.00 .whl2/warp.so.xz.01 | xz -d > "$SITE/warp/bin/warp.so"
        xz -dc "$STAGE"/warp-clang.so.xz > "$SITE/warp/bin/warp-clang.so"
    fi
    for dir in .whl3 .whl4; do
        if ls "$dir"/*.whl > /dev/null 2>&1; then
            python3 -m pip install -q --no-deps --no-index --target "$SITE" "$dir"/*.whl || true
        fi
    done
    # The package as it installs (kernels/ and training/ mapped into monocloth_warp), without pip.
    rm -rf "$PKG" && mkdir -p "$PKG/monocloth_warp"
    for entry in "$ROOT"/monocloth_warp/*; do ln -s "$entry" "$PKG/monocloth_warp/"; done
    ln -s "$ROOT/kernels" "$PKG/monocloth_warp/kernels"
    ln -s "$ROOT/training" "$PKG/monocloth_warp/training"
}

export PYTHONPATH=$PKG:$SITE${PYTHONPATH:+:$PYTHONPATH}
export PATH=$SITE/bin:$PATH

tests() {
    python3 -c "import warp as wp; wp.init(); print('warp', wp.__version__, 'cuda', wp.is_cuda_available())"
    python3 -P -m pytest -q -p no:cacheprovider tests/kernels tests/cloth -k cuda \
        --junitxml="$OUT/junit_cuda.xml" 2>&1 | tail -40 | tee "$OUT/pytest_cuda.txt"
}

bench_small() {
    python3 examples/benchmarks/bench_lbs_graph.py --device cuda --out "$OUT/bench_lbs_graph_cuda.json" 2>&1 | tail -30
    python3 examples/benchmarks/bench_cloth.py --device cuda --out "$OUT/bench_cloth_cuda.json" 2>&1 | tail -20
}

bench_splat() {
    MAX_JOBS=${MAX_JOBS:-16} python3 examples/benchmarks/bench_splat.py --device cuda --out "$OUT/bench_splat_cuda.json" 2>&1 | tail -30
}

for step in "$@"; do
    echo "=== $step"
    "$step"
done
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv > "$OUT/gpu.txt" 2>&1 || true
