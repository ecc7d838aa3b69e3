#!/usr/bin/env bash
# CUDA evidence on a borrowed GPU machine that has PyTorch but not warp-lang (the project's `device`
# tool). One call carries at most 64 MiB, and carried folders do not survive to the next call, so the
# wheels come in two ignored folders, each copied to a staging folder outside the tree on arrival:
#   .gpu1/  warp.so.xz.00, warp-clang.so.xz; the two entries of the project's body-model cache
#           (~/.cache/monocloth_warp/body/anny-*.npz) that the default subject's body and its
#           appearance use, so that the synthetic subject and the fit run without Anny (whose own
#           cache is 790 MB)
#   .gpu2/  warp.so.xz.01, warp_slim.tar.xz (warp's wheel without its two libraries); trimesh, libigl,
#           roma, smplx, pytorch-msssim, plyfile, imageio (the machine's image has the rest:
#           scikit-image, pillow, tqdm, rich, jaxtyping, ninja, opencv, scipy, ...)
#           (each folder with the tracked tree, ~3.6 MB in 2026-12, must stay under 64 MiB: 63 and 60 MB)
#   .gpu3/  gsplat (the splatting benchmark); the cache entries of Anny's default and a heavy phenotype (bench_use)
#   .gpu5/  a pretraining corpus (without its evaluation meshes and novel views) and as many of its
#           body-model entries as fit (`pack_prior`), for `prior_study`
#   .gpu7/  subjects made by `monocloth prepare` here (`pack_prepared`), for `study` to fit on the machine
#   .gpu6/  the rest of the local body-model cache (~/.cache/monocloth_warp/body), so that `study`
#           can generate the suite's subjects (other phenotypes than the default) on the machine
# `bash tools/cuda_session.sh pack`, run here (not on the device machine), builds the three
# folders from PyPI and the local body-model cache (one fit or `monocloth synth` here fills that).
# Calls, back to back (the machine is given back after ~30 s idle; a fresh one needs 1 and 2 again):
#   1. carry .gpu1:  bash tools/cuda_session.sh stage .gpu1
#   2. carry .gpu2:  bash tools/cuda_session.sh stage .gpu2 setup tests fit_gpu
#   3. carry .gpu3:  bash tools/cuda_session.sh stage .gpu3 setup profile bench_splat bench_variants
#   4. carry .gpu6:  STUDY="..." JOBS=8 bash tools/cuda_session.sh stage .gpu6 study
#   5. carry .gpu5:  PRIOR_ARGS="..." bash tools/cuda_session.sh stage .gpu5 prior_study
#   6. carry .gpu7:  STUDY="prep:prep-tight:" bash tools/cuda_session.sh stage .gpu7 prepared study
#      (after 4, whose .gpu6 makes the ground-truth subjects; `pack_prepared` builds .gpu7 here)
#   7. a suite A/B against another tree: BASELINE=REV bash tools/cuda_session.sh pack_baseline (here), then
#      carry .gpu6 and .gpu8: STUDY="base-default:default: new-default:default: ..." stage .gpu6 stage .gpu8
#      baseline study (entries named base-* run the baseline's package; FIT_ARGS="--device cpu --threads 1"
#      fits on the machine's CPU cores instead)
#   (fit_gpu again resumes a fit cut at 600 s; bench_small: the LBS/graph and cloth benchmarks;
#   bench_variants: bench_splat --plain). The tool brings back a few files per call: many-file
#   results come back as one tarball.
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

pack() {  # run locally: build .gpu1, .gpu2 and .gpu3 for the device machine (Python 3.12, x86-64)
    local py=${PYTHON:-.venv/bin/python} dl=build/gpu_wheels
    local plat="--only-binary=:all: --python-version 3.12 --implementation cp --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64"
    version() { "$py" -c "import importlib.metadata as m; print(m.version('$1'))"; }
    rm -rf "$dl" .gpu1 .gpu2 .gpu3 && mkdir -p "$dl/warp" .gpu1 .gpu2 .gpu3
    "$py" -m pip download -q --no-deps $plat -d "$dl" "warp-lang==$(version warp-lang)" || return 1
    (cd "$dl/warp" && unzip -q ../warp_lang-*.whl)
    # two equal halves: each folder, with the tree (~2 MB), must stay under a call's 64 MiB
    xz -T2 -9 -c "$dl/warp/warp/bin/warp.so" > "$dl/warp.so.xz"
    split -n 2 -d "$dl/warp.so.xz" .gpu1/warp.so.xz. && mv .gpu1/warp.so.xz.01 .gpu2/
    xz -T2 -9 -c "$dl/warp/warp/bin/warp-clang.so" > .gpu1/warp-clang.so.xz
    rm "$dl/warp/warp/bin/warp.so" "$dl/warp/warp/bin/warp-clang.so"
    tar cJf .gpu2/warp_slim.tar.xz -C "$dl/warp" .
    for name in trimesh libigl roma smplx pytorch-msssim plyfile imageio; do
        "$py" -m pip download -q --no-deps $plat -d .gpu2 "$name==$(version $name)" || return 1
    done
    # Body-model cache entries, by the loads that read them (each is built here if missing): the
    # default subject's body and appearance for the fit (.gpu1); Anny's default phenotype, the
    # benchmark's heavy one for bench_use (.gpu3).
    "$py" - .gpu1 .gpu3 <<'PY' || return 1
import shutil, sys
sys.path.insert(0, "examples/benchmarks")
from bench_animate import HEAVY
from monocloth_warp.body import cache, load_body_model
from monocloth_warp.synth import anny_appearance
from monocloth_warp.synth.default_subject import DEFAULT_PHENOTYPE
read = []
cached = cache.cached
cache.cached = lambda path, *a, **k: (read.append(path), cached(path, *a, **k))[1]
def stage(folder, *loads):
    read.clear()
    for load in loads:
        load()
    for path in dict.fromkeys(read):
        shutil.copy(path, folder)
subject_body = lambda: load_body_model("anny", phenotype=dict(DEFAULT_PHENOTYPE))
stage(sys.argv[1], subject_body, lambda: anny_appearance.anny_appearance(subject_body()))
stage(sys.argv[2], lambda: load_body_model("anny"), lambda: load_body_model("anny", phenotype=HEAVY))
PY
    "$py" -m pip download -q --no-deps --only-binary=:all: -d .gpu3 "gsplat==${GSPLAT_VERSION:-1.5.3}" || return 1
    du -sh .gpu1 .gpu2 .gpu3
    local tree limit=$((64 * 1024 * 1024))
    tree=$(git ls-files -z | xargs -0 du -cb 2>/dev/null | tail -1 | cut -f1)
    for folder in .gpu1 .gpu2 .gpu3; do  # a call carries the tracked tree with the folder
        local total=$(( $(du -sb "$folder" | cut -f1) + tree ))
        [ "$total" -lt "$limit" ] || echo "warning: $folder with the tree is $total bytes, over a call's 64 MiB"
    done
}

setup() {
    if [ ! -f "$SITE/warp/bin/warp.so" ]; then
        mkdir -p "$SITE"
        tar xJf "$STAGE"/warp_slim.tar.xz -C "$SITE"
        cat "$STAGE"/warp.so.xz.00 "$STAGE"/warp.so.xz.01 | xz -d > "$SITE/warp/bin/warp.so"
        xz -dc "$STAGE"/warp-clang.so.xz > "$SITE/warp/bin/warp-clang.so"
    fi
    for wheel in "$STAGE"/*.whl; do  # each staged wheel once (gsplat's folder may come later)
        marker="$SITE/.installed-$(basename "$wheel")"
        [ -f "$marker" ] || { python3 -m pip install -q --no-deps --no-index --no-compile --target "$SITE" "$wheel" && touch "$marker"; }
    done
    # imageio-ffmpeg's wheel (68 MB, an ffmpeg binary) is over what a call carries; the fit and the
    # tests write no video, so a stand-in lets monocloth_warp.export import.
    if ! python3 -c "import imageio_ffmpeg" 2>/dev/null; then
        mkdir -p "$SITE/imageio_ffmpeg" && echo "# stand-in: no video is written here" > "$SITE/imageio_ffmpeg/__init__.py"
    fi
    # The body-model cache entries were built with anny 0.6.2 and their keys name its version, which
    # is read from the package's metadata; the package itself (48 MB) is not needed to read them.
    if ! python3 -c "import importlib.metadata as m; m.version('anny')" 2>/dev/null; then
        mkdir -p "$SITE/anny-0.6.2.dist-info"
        printf 'Metadata-Version: 2.1\nName: anny\nVersion: 0.6.2\n' > "$SITE/anny-0.6.2.dist-info/METADATA"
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

diag() {
    # Re-run what failed on CUDA last time, and look for the part of a solver step that is not
    # deterministic there.
    python3 -P -m pytest -q -p no:cacheprovider "tests/kernels/test_splat.py::test_gradcheck_float64" \
        "tests/cloth/test_solver.py::test_runs_are_bitwise_reproducible" 2>&1 | tail -5
    python3 -P examples/benchmarks/solver_determinism.py --device cuda 2>&1 | grep -v "^Module" | tee "$OUT/solver_determinism.txt"
}

bench_small() {
    python3 examples/benchmarks/bench_lbs_graph.py --device cuda --out "$OUT/bench_lbs_graph_cuda.json" 2>&1 | tail -14
    python3 examples/benchmarks/bench_cloth.py --device cuda --out "$OUT/bench_cloth_cuda.json" 2>&1 | tail -12
}

profile() {
    for size in ${PROFILE_SIZES:-1920x1080 960x540}; do
        python3 -P examples/benchmarks/profile_splat.py --device cuda --size $size --count 100000 \
            --out "$OUT/profile_splat_$size.json" 2>&1 | grep -v "^Module" | tee -a "$OUT/profile_splat.txt"
    done
}

profile_step() {  # issue 19's per-stage profile of a training step (profile_step.py) on CUDA, per PROFILE_PRESETS
    body_cache
    for preset in ${PROFILE_PRESETS:-default paper}; do
        python3 -P examples/benchmarks/profile_step.py --device cuda --preset "$preset" \
            --json "$OUT/profile_step_cuda_$preset.json" 2>&1 | grep -v "^Module" | tee -a "$OUT/profile_step_cuda.txt"
    done
}

prepared() {  # subjects made by `monocloth prepare` here (pack_prepared), for `study` to fit by their names;
    # NAME-bare is each without its geometry priors (hard links), whose fit builds them itself on CUDA
    mkdir -p /tmp/mcw_subjects && tar xf "$STAGE"/prepared.tar -C /tmp/mcw_subjects || return 1
    python3 - /tmp/mcw_subjects <<'PY'
import json, pathlib, shutil, subprocess, sys
for doc in sorted(pathlib.Path(sys.argv[1]).glob("*/subject.json")):
    bare = doc.parent.with_name(doc.parent.name + "-bare")
    meta = json.loads(doc.read_text())
    if doc.parent.name.endswith("-bare") or bare.exists() or "normals" not in meta["channels"]:
        continue
    subprocess.run(["cp", "-al", str(doc.parent), str(bare)], check=True)
    meta["channels"] = [c for c in meta["channels"] if c not in ("normals", "depths")]
    for key in ("normals", "depths"):
        meta.get("channel_sources", {}).pop(key, None)
    (bare / "subject.json").unlink()  # a hard link to the original's: replaced, not written through
    (bare / "subject.json").write_text(json.dumps(meta, indent=1))
    shutil.rmtree(bare / "normals")
    shutil.rmtree(bare / "depth")
    print(bare.name)
PY
}

bench_splat() {
    MAX_JOBS=${MAX_JOBS:-16} python3 examples/benchmarks/bench_splat.py --device cuda \
        --out "$OUT/bench_splat_cuda.json" 2>&1 | tee "$OUT/bench_splat_cuda.txt" | tail -30
}

bench_variants() {  # bench_splat with the tile-sum, exact-math kernels (--plain), gsplat alongside again
    MAX_JOBS=${MAX_JOBS:-16} python3 examples/benchmarks/bench_splat.py --device cuda --plain --sizes 1920x1080 \
        --counts 100000 500000 --out "$OUT/bench_splat_cuda_plain.json" 2>&1 | tee "$OUT/bench_splat_cuda_plain.txt" | tail -8
}

body_cache() {  # the staged body-model cache entries, in a cache folder the package then reads
    export MONOCLOTH_CACHE_DIR=/tmp/mcw_cache
    mkdir -p "$MONOCLOTH_CACHE_DIR/body" && cp -n "$STAGE"/anny-*.npz "$MONOCLOTH_CACHE_DIR/body/" 2>/dev/null
}

bench_use() {  # skinning (warm cache only: a cold load needs Anny itself) and using an avatar
    body_cache
    python3 -P examples/benchmarks/bench_body.py --device cuda --json "$OUT/bench_body_cuda.json" 2>&1 | tail -8
    python3 -P examples/benchmarks/bench_animate.py --device cuda --json "$OUT/bench_animate_cuda.json" 2>&1 | tail -8
}

fit_gpu() {
    # Issue 7's GPU target: a 540x960, 300-frame synthetic subject, the default preset, on CUDA.
    body_cache
    SUBJECT=/tmp/mcw_subject540
    if [ ! -f "$SUBJECT/subject.json" ]; then
        /usr/bin/time -f "synth %e s" python3 -P -m monocloth_warp.cli synth --device cuda --width 540 \
            --height 960 --frames 300 --motion walk_turn_long --out "$SUBJECT" -q 2>&1 | tee "$OUT/synth540.txt"
    fi
    RUN=/tmp/mcw_fit540
    RESUME=""
    [ -d "$RUN/checkpoints" ] && RESUME=--resume
    # FIT_LIMIT (s) ends the fit inside the call's limit, so that its output and files come back
    timeout --signal=INT "${FIT_LIMIT:-86400}" python3 -P -m monocloth_warp.cli fit "$SUBJECT" --device cuda --preset "${PRESET:-default}" --out "$RUN" \
        --set optim.checkpoint_every=200 $RESUME 2>&1 | tr '\r' '\n' | grep -v "it/s\]$" | tail -40
    mkdir -p "$OUT/fit540"
    cp "$RUN"/*.json "$RUN"/*.jsonl "$RUN"/*.png "$OUT/fit540/" 2>/dev/null
    nvidia-smi --query-gpu=name,memory.used --format=csv >> "$OUT/fit540/gpu.txt" 2>&1
}

quality() {
    # Fits of the default subject (384², 118 training frames) on CUDA, one per QUALITY entry
    # "NAME:PRESET:OVERRIDES" (overrides comma-separated --set values), to see what more Gaussians or
    # more steps buy; each is resumable (checkpoints every 400 steps) and bounded by FIT_LIMIT.
    body_cache
    local subject
    subject=$(python3 -P -c "from monocloth_warp.synth.default_subject import make_default_subject as m; print(m(device='cuda'))" | tail -1) || return 1  # Warp prints to stdout too
    mkdir -p "$OUT/quality"
    for entry in ${QUALITY:-base:default:}; do
        local name=${entry%%:*} rest=${entry#*:}
        local preset=${rest%%:*} overrides=${rest#*:} sets=() resume=""
        [ -n "$overrides" ] && for o in ${overrides//,/ }; do sets+=(--set "$o"); done
        [ -f "/tmp/q_$name/metrics.json" ] && { echo "$name: done"; continue; }
        [ -d "/tmp/q_$name/checkpoints" ] && resume=--resume
        echo "--- $name: --preset $preset ${sets[*]}"
        timeout --signal=INT "${FIT_LIMIT:-86400}" python3 -P -m monocloth_warp.cli fit "$subject" --device cuda \
            --preset "$preset" --out "/tmp/q_$name" --set optim.checkpoint_every=400 "${sets[@]}" $resume -q 2>&1 | tail -8
        [ -f "/tmp/q_$name/metrics.json" ] && cp "/tmp/q_$name/metrics.json" "$OUT/quality/$name.json" && python3 -c "
import json, sys; m = json.load(open(sys.argv[1]))
print(sys.argv[2], 'fit %.0f s' % m['fit_seconds'], 'held-out %.2f dB masked %.2f SSIM %.4f' % tuple(m['heldout'][k] for k in ('psnr', 'psnr_masked', 'ssim')),
      'novel %.2f' % m['novel_view']['psnr'], 'chamfer %.2f cm' % m['cloth']['chamfer_cm'])" "/tmp/q_$name/metrics.json" "$name"
    done
}

study() {
    # Short fits of the suite's subjects on CUDA, JOBS at a time on the one GPU, for studies of a
    # lever: one per STUDY entry "NAME:SUBJECT_PRESET:OVERRIDES" (overrides comma-separated --set
    # values), each with FIT_ARGS (default: 192², 750 steps, the cloth set fixed at 150, as
    # docs/fidelity.md's protocol). The subjects are generated here (monocloth synth --preset, on
    # CUDA) from the body-model cache entries staged from .gpu6 (pack_prior). Resumable per fit.
    # The device tool brings back only a few files per call: the fits' files go to $OUT/study.tar
    # (metrics, the last log row, the comparison image and the console output of each), and the table
    # to $OUT/study.txt. FIT_CMD replaces `python3 -P -m monocloth_warp.cli` (e.g. `python3 -P probe.py`).
    body_cache
    local keep=/tmp/mcw_study
    mkdir -p "$keep"
    local presets
    presets=$(for entry in $STUDY; do rest=${entry#*:}; echo "${rest%%:*}"; done | sort -u)
    for preset in $presets; do
        [ -f "/tmp/mcw_subjects/$preset/subject.json" ] && continue
        python3 -P -m monocloth_warp.cli synth --preset "$preset" --device cuda --out "/tmp/mcw_subjects/$preset" -q \
            > "$keep/synth_$preset.txt" 2>&1 &
    done
    wait
    local args=${FIT_ARGS:---downscale 2 --set optim.steps=750 --set optim.decomposition_steps=150}  # an entry's --set comes later and wins
    run_one() {
        local name=$1 preset=$2 overrides=$3 sets=() resume=""
        [ -n "$overrides" ] && for o in ${overrides//,/ }; do sets+=(--set "$o"); done
        [ -f "/tmp/s_$name/metrics.json" ] && return 0
        [ -d "/tmp/s_$name/checkpoints" ] && resume=--resume
        local cmd=${FIT_CMD:-python3 -P -m monocloth_warp.cli}
        # an entry named base-*: the baseline tree's package (the `baseline` step), e.g. for a suite A/B
        [ "${name#base-}" != "$name" ] && cmd="env PYTHONPATH=/tmp/mcw_pkg_base:$SITE python3 -P -m monocloth_warp.cli"
        # shellcheck disable=SC2086  # FIT_CMD: another entry point taking the CLI's arguments (a probe script)
        timeout --signal=INT "${FIT_LIMIT:-86400}" $cmd fit "/tmp/mcw_subjects/$preset" \
            --device cuda $args --set optim.checkpoint_every=250 "${sets[@]}" --out "/tmp/s_$name" $resume -q \
            > "$keep/$name.txt" 2>&1
        cp "/tmp/s_$name/metrics.json" "$keep/$name.json" 2>/dev/null
        cp "/tmp/s_$name/comparison.png" "$keep/$name.png" 2>/dev/null
        tail -1 "/tmp/s_$name/log.jsonl" > "$keep/$name.last.json" 2>/dev/null
    }
    local running=0
    for entry in $STUDY; do
        local name=${entry%%:*} rest=${entry#*:}
        run_one "$name" "${rest%%:*}" "${rest#*:}" &
        running=$((running + 1))
        if [ "$running" -ge "${JOBS:-4}" ]; then wait -n; running=$((running - 1)); fi
    done
    wait
    tar cf "$OUT/study.tar" -C "$keep" .
    python3 - "$keep" <<'PY' | tee "$OUT/study.txt"
import json, pathlib, sys
for path in sorted(pathlib.Path(sys.argv[1]).glob("*.json")):
    if path.name.endswith(".last.json"):
        continue
    m = json.loads(path.read_text())
    last = path.with_name(path.stem + ".last.json")
    train = json.loads(last.read_text()).get("psnr", float("nan")) if last.exists() else float("nan")
    pair = lambda key: " / ".join(f"{m[key][k]:.2f}" if m.get(key, {}).get(k) is not None else "-" for k in ("psnr", "psnr_masked"))
    print(f"{path.stem:28s} held-out {pair('heldout')}  fitted poses {pair('heldout_fitted_poses')}  novel "
          f"{pair('novel_view')}  train person {train:.2f}  fit {m['fit_seconds']:.0f} s")
PY
}

pack_baseline() {  # run locally: .gpu8/baseline.tar.gz, the tree at BASELINE (a git revision), for `baseline`
    mkdir -p .gpu8 && git archive "${BASELINE:?BASELINE=REVISION}" | gzip -9 > .gpu8/baseline.tar.gz && ls -l .gpu8
}

baseline() {  # the staged baseline tree mapped as a package at /tmp/mcw_pkg_base (study's base-* entries)
    rm -rf /tmp/mcw_base /tmp/mcw_pkg_base && mkdir -p /tmp/mcw_base /tmp/mcw_pkg_base/monocloth_warp
    tar xzf "$STAGE/baseline.tar.gz" -C /tmp/mcw_base || return 1
    for entry in /tmp/mcw_base/monocloth_warp/*; do ln -s "$entry" /tmp/mcw_pkg_base/monocloth_warp/; done
    ln -s /tmp/mcw_base/kernels /tmp/mcw_pkg_base/monocloth_warp/kernels
    ln -s /tmp/mcw_base/training /tmp/mcw_pkg_base/monocloth_warp/training
    PYTHONPATH=/tmp/mcw_pkg_base:$SITE python3 -P -c "import monocloth_warp.training.trainer as t; print('baseline', t.__file__)"
}

pack_prior() {  # run locally: .gpu5 (a corpus without its evaluation meshes and novel views) and .gpu6
    # (the body-model cache) for `study` and `prior_study`. CORPUS (default runs/prior_corpus) is made here first:
    # monocloth synth-corpus --count 8 --frames 60 --size 192 --out runs/prior_corpus
    # Each folder must stay under a call's 64 MiB: the corpus's own body-model entries go with it while
    # they fit (PACK_MB, default 56), the rest (and every other entry but Anny's shape basis, which only
    # prepare's body fit reads) to .gpu6.
    local corpus=${CORPUS:-runs/prior_corpus} py=${PYTHON:-.venv/bin/python}
    [ -f "$corpus/corpus.json" ] || { echo "no corpus at $corpus"; return 1; }
    rm -rf .gpu5 .gpu6 build/prior_corpus && mkdir -p .gpu5 .gpu6 build/prior_corpus
    cp -r "$corpus"/. build/prior_corpus/
    # The garment meshes and the novel views are ground truth for evaluation; pretraining reads neither.
    "$py" - build/prior_corpus <<'PY' || return 1
import json, pathlib, shutil, sys
for doc in pathlib.Path(sys.argv[1]).glob("subject_*/subject.json"):
    meta = json.loads(doc.read_text())
    meta.pop("meshes", None)
    meta.pop("novel_views", None)
    doc.write_text(json.dumps(meta, indent=1))
    shutil.rmtree(doc.parent / "meshes", ignore_errors=True)
    shutil.rmtree(doc.parent / "novel", ignore_errors=True)
PY
    tar cf .gpu5/prior_corpus.tar -C build prior_corpus
    "$py" - build/prior_corpus .gpu5 .gpu6 "${PACK_MB:-56}" <<'PY' || return 1
import json, pathlib, shutil, sys
from monocloth_warp.body import cache
from monocloth_warp.data import load_subject
from monocloth_warp.training.run import body_for_subject
corpus, with_corpus, rest, budget = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2]), pathlib.Path(sys.argv[3]), float(sys.argv[4])
read = []
cached = cache.cached
cache.cached = lambda path, *a, **k: (read.append(pathlib.Path(path)), cached(path, *a, **k))[1]
for doc in sorted(corpus.glob("subject_*/subject.json")):
    body_for_subject(load_subject(doc.parent))
size = sum(p.stat().st_size for p in with_corpus.iterdir()) / 2**20
folder = cache.cache_root() / "body"
mine = list(dict.fromkeys(read))
for path in mine:
    mb = path.stat().st_size / 2**20
    target = with_corpus if size + mb <= budget else rest
    size += mb if target is with_corpus else 0
    shutil.copy(path, target)
for path in folder.glob("anny-*.npz"):
    if path not in mine and not path.name.startswith("anny-shape-"):
        shutil.copy(path, rest)
PY
    du -sh .gpu5 .gpu6
}

pack_prepared() {  # run locally: .gpu7, prepared subjects (PREPARED="NAME=FOLDER ...") without their overlays
    rm -rf .gpu7 build/prepared && mkdir -p .gpu7 build/prepared
    for entry in $PREPARED; do
        cp -r "${entry#*=}" "build/prepared/${entry%%=*}" && rm -rf "build/prepared/${entry%%=*}/prepare"
    done
    tar cf .gpu7/prepared.tar -C build/prepared . && du -sh .gpu7
}

prior_corpus() {  # the staged .gpu5 corpus, unpacked once into /tmp/mcw_corpus/prior_corpus
    [ -d /tmp/mcw_corpus/prior_corpus ] || { mkdir -p /tmp/mcw_corpus && tar xf "$STAGE"/prior_corpus.tar -C /tmp/mcw_corpus; }
}

bench_pretrain() {  # pretraining throughput on this machine's CPU cores, 1 against PROCS gloo processes (staged .gpu5 corpus)
    body_cache
    export PYTHONSAFEPATH=1
    prior_corpus
    for procs in ${PROCS:-2 4}; do
        python3 -P examples/benchmarks/bench_pretrain.py --corpus /tmp/mcw_corpus/prior_corpus --subjects 8 \
            --steps "${STEPS:-12}" --warmup 2 --procs "$procs" --json "$OUT/bench_pretrain_cpu_p$procs.json" 2>&1 | grep -v "^Module" | tail -6
    done
}

prior_study() {  # the with/without-prior study (study_prior.py) on the staged corpus; PRIOR_ARGS adds options
    body_cache
    export PYTHONSAFEPATH=1  # its child processes too: the tree's monocloth_warp/ must not shadow the mapped one
    prior_corpus
    timeout --signal=INT "${FIT_LIMIT:-86400}" python3 -P examples/benchmarks/study_prior.py --out /tmp/mcw_prior_study \
        --corpus /tmp/mcw_corpus/prior_corpus --device cuda ${PRIOR_ARGS:-} 2>&1 | grep -v "^Module" | tail -40
    # one tarball (the device tool brings back only a few files per call): the tables, the
    # pretraining log, every arm's metrics, log and comparison image
    (cd /tmp/mcw_prior_study && find . \( -name metrics.json -o -name result.json -o -name 'prior_study.*' \
        -o -name log.jsonl -o -name comparison.png -o -path ./prior/prior.pt \) | tar cf "$OUT/prior_study.tar" -T -)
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
