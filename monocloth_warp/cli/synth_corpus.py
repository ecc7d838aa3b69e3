"""Write a corpus of varied synthetic subjects for pretraining (monocloth pretrain), our stand-in for the
paper's X-Humans subjects.

Subject i (OUT/subject_IIII) gets its body phenotype, skin tone, garment, fabric, motion, camera,
light and seed from a random generator seeded by (--seed, i): the same subject whatever --count or
--jobs. Each subject is written atomically (a killed run leaves no half subject; its hidden
.partial folder is cleared and the subject redone on the next run), finished ones are skipped, so
running the command again resumes it, and a larger --count extends the corpus. --jobs generates
subjects in parallel processes. OUT/corpus.json lists the subjects and their configurations.

examples:
  monocloth synth-corpus --count 20 --out corpus                       # 20 subjects, 90 frames, 256²
  monocloth synth-corpus --count 4 --out tiny --frames 6 --size 32 --quick   # seconds per subject (tests, CI)
  monocloth synth-corpus --count 100 --out corpus --jobs 8 --garments skirt,dress
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from monocloth_warp.errors import UserError

from ._command import Command, checked_device, log_to_stderr, quiet_warp, writable_output
from .synth import FABRICS, GARMENTS, SKIN_TONES

# Motions a corpus subject draws from (the built-in motions held out of training are never among them).
MOTIONS = ("walk_turn", "walk_circle", "turn_and_swing", "walk")
MANIFEST = "corpus.json"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--count", type=int, required=True, help="number of subjects (subject_0000 … )")
    p.add_argument("--out", type=Path, required=True, help="corpus folder")
    p.add_argument("--seed", type=int, default=0, help="corpus seed: subject i is drawn from (seed, i)")
    p.add_argument("--jobs", type=int, default=1, help="subjects generated in parallel processes (default 1)")
    p.add_argument(
        "--garments", default=",".join(GARMENTS), help=f"garments to draw from (default {','.join(GARMENTS)})"
    )
    p.add_argument("--frames", type=int, default=90, help="frames per subject (default 90)")
    p.add_argument("--size", type=int, default=256, metavar="PX", help="square image size (default 256)")
    p.add_argument("--novel-views", type=int, default=2, help="novel-view cameras per test frame (default 2)")
    p.add_argument(
        "--quick",
        action="store_true",
        help="small textures, one ray per pixel, no shadows, coarse garments (tiny corpora for tests and CI)",
    )
    p.add_argument("--device", default="cpu", help="where to simulate and ray-cast: cpu (default) or cuda[:i]")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")


def subject_config(index: int, seed: int, *, garments, frames: int, size: int, novel_views: int, quick: bool):
    """The :class:`~monocloth_warp.synth.DefaultSubjectConfig` of corpus subject ``index``: every varied
    field drawn, in a fixed order, from ``numpy.random.default_rng([seed, index])``."""
    import numpy as np

    from monocloth_warp.synth.choreography import SEQUENCES
    from monocloth_warp.synth.default_subject import DefaultSubjectConfig

    rng = np.random.default_rng([seed, index])
    phenotype = (
        ("gender", rng.uniform(0.0, 1.0)),
        ("age", rng.uniform(0.2, 0.8)),
        ("muscle", rng.uniform(0.2, 0.8)),
        ("weight", rng.uniform(0.2, 0.8)),
        ("height", rng.uniform(0.3, 0.7)),
        ("proportions", rng.uniform(0.4, 0.6)),
    )
    draws = {
        "skin_tone": SKIN_TONES[rng.integers(len(SKIN_TONES))],
        "garment": garments[rng.integers(len(garments))],
        "fabric": FABRICS[rng.integers(len(FABRICS))],
        "motion": MOTIONS[rng.integers(len(MOTIONS))],
        "camera": ("static", "orbit", "handheld")[rng.integers(3)],
        "camera_distance": rng.uniform(2.8, 3.6),
        "camera_elevation": rng.uniform(0.1, 0.4),
        "fov_y_deg": rng.uniform(35.0, 45.0),
        "ambient": rng.uniform(0.25, 0.5),
        "light": rng.uniform(0.6, 0.9),
        "seed": int(rng.integers(2**31)),
    }
    if draws["motion"] == "walk" and draws["camera"] == "static":
        draws["camera"] = "orbit"  # a straight walk leaves a static camera's view
    fps = 30.0
    if draws["motion"] in SEQUENCES:
        longest = sum(s.duration for s in SEQUENCES[draws["motion"]])
        if (frames - 1) / fps > longest:
            draws["motion"] = "walk_turn_long"
    phenotype = tuple((name, round(float(v), 4)) for name, v in phenotype)
    draws = {k: round(float(v), 4) if isinstance(v, float) else v for k, v in draws.items()}
    quality = {"texture_size": 128, "supersample": 1, "shadow_samples": 0, "garment_spacing": 0.05,
               "substeps": 4, "settle_seconds": 0.5} if quick else {}  # fmt: skip
    return DefaultSubjectConfig(width=size, height=size, frames=frames, fps=fps, phenotype=phenotype,
                                novel_views=novel_views, **draws, **quality)  # fmt: skip


def make_subject(path: Path, config, device: str) -> str:
    """Generate one subject (in a worker process); returns its folder's name."""
    quiet_warp()
    import torch

    from monocloth_warp.synth.default_subject import make_default_subject

    torch.set_num_threads(1)
    for partial in path.parent.glob(f".{path.name}.*.partial"):  # left by a killed run
        shutil.rmtree(partial, ignore_errors=True)
    make_default_subject(path, config, device=device)
    return path.name


def run(args: argparse.Namespace) -> int:
    if args.count < 1:
        raise UserError(f"--count: expected a number of subjects ≥ 1, got {args.count}")
    if args.jobs < 1:
        raise UserError(f"--jobs: expected a number of processes ≥ 1, got {args.jobs}")
    garments = tuple(g.strip() for g in args.garments.split(",") if g.strip())
    unknown = sorted(set(garments) - set(GARMENTS))
    if unknown or not garments:
        raise UserError(f"--garments: expected names from {', '.join(GARMENTS)}, got {args.garments!r}")
    checked_device(args.device)
    writable_output(args.out)
    quiet_warp()
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    from monocloth_warp.data.files import atomic_write_bytes
    from monocloth_warp.synth.default_subject import _holds

    log = log_to_stderr(args.quiet)
    options = dict(garments=garments, frames=args.frames, size=args.size, novel_views=args.novel_views,
                   quick=args.quick)  # fmt: skip
    try:
        configs = [subject_config(i, args.seed, **options) for i in range(args.count)]
    except ValueError as err:
        raise UserError(str(err).replace("DefaultSubjectConfig.frames", "--frames")
                        .replace("DefaultSubjectConfig.width", "--size")) from None  # fmt: skip
    paths = [args.out / f"subject_{i:04d}" for i in range(args.count)]
    todo = [i for i in range(args.count) if not _holds(paths[i], configs[i])]
    for i in todo:
        if paths[i].exists():
            raise FileExistsError(
                f"{paths[i]}: holds another subject than this corpus' subject {i} (another --seed or options?); "
                "remove it or write the corpus elsewhere"
            )
    log(f"corpus {args.out}: {args.count - len(todo)} of {args.count} subjects present, {len(todo)} to generate")
    args.out.mkdir(parents=True, exist_ok=True)
    if args.jobs == 1 or len(todo) <= 1:
        for i in todo:
            make_subject(paths[i], configs[i], args.device)
            log(f"subject {i}: {paths[i]}")
    else:
        with ProcessPoolExecutor(min(args.jobs, len(todo)), mp_context=get_context("spawn")) as pool:
            futures = {i: pool.submit(make_subject, paths[i], configs[i], args.device) for i in todo}
            for i, future in futures.items():
                future.result()
                log(f"subject {i}: {paths[i]}")
    import dataclasses

    manifest = {
        "seed": args.seed,
        "subjects": [
            {"name": p.name, "config": {**dataclasses.asdict(c), "phenotype": dict(c.phenotype)}}
            for p, c in zip(paths, configs, strict=True)
        ],
    }
    atomic_write_bytes(args.out / MANIFEST, json.dumps(manifest, indent=1).encode())
    print(args.out)
    return 0


COMMAND = Command("synth-corpus", "write a corpus of varied synthetic subjects (for pretrain)", add_arguments, run,
                  __doc__, order=11)  # fmt: skip
