"""Stage 1 of the two-stage strategy: learn the shared networks (CloSim, the cloth classifier, the
pose-dependent body offsets and the latent code's triplane decoder) across a corpus of subjects, each
with a 64-d latent code of its own (monocloth_warp.training.pretrain says how it is factored).

CORPUS is a folder of subject folders in any supported layout (monocloth synth-corpus writes one;
X-Humans takes count, <subject>/train/TakeN). PRIOR_DIR gets config.json, subjects.json, log.jsonl,
checkpoints/ (with optimiser and RNG state; --resume continues) and prior.pt, which
`monocloth fit SUBJECT --prior PRIOR_DIR` starts from. Every step trains every subject once.

Data-parallel under torchrun (gloo on the CPU, NCCL with --device cuda, one GPU per process):
subjects are sharded across processes and only the shared networks' gradients are all-reduced.
With more processes than GPUs the processes share them round-robin and all-reduce through gloo
(NCCL takes one process per GPU): a single GPU that one process leaves mostly idle then runs several.

examples:
  monocloth pretrain corpus --out runs/prior --preset fast --steps 50
  torchrun --nproc-per-node 2 -m monocloth_warp.cli pretrain corpus --out runs/prior --threads 1
  torchrun --nproc-per-node 8 -m monocloth_warp.cli pretrain corpus --out runs/prior --device cuda
  torchrun --nproc-per-node 4 -m monocloth_warp.cli pretrain corpus --out runs/prior --device cuda  # on 1 GPU
  monocloth pretrain corpus --out runs/prior --resume
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from monocloth_warp.errors import UserError

from ._command import Command, checked_device, log_to_stderr, quiet_warp, set_threads, user_input, writable_output
from .fit import PRESETS


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("corpus", type=Path, help="folder of subject folders (any supported layout)")
    p.add_argument("--out", type=Path, required=True, help="prior directory (checkpoints, log, prior.pt)")
    p.add_argument("--preset", default="default", choices=PRESETS, help="fit configuration preset (default: default)")
    p.add_argument("--config", type=Path, metavar="JSON", help="a full fit configuration (a run's config.json)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a configuration field, e.g. optim.steps=500 (JSON values; repeatable)")  # fmt: skip
    p.add_argument("--steps", type=int, help="pretraining steps (each trains every subject once)")
    p.add_argument("--format", default=None, help="the subjects' layout (default: auto, per subject)")
    p.add_argument("--resume", action="store_true", help="continue from the newest checkpoint in --out")
    p.add_argument("--device", default=None, help="cpu (default) or cuda (under torchrun: cuda:LOCAL_RANK)")
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        metavar="N",
        help="CPU threads per process, torch's and the Warp passes' (default 1)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")


def resolve(args: argparse.Namespace):
    """The fit configuration the options describe (before :func:`~monocloth_warp.training.pretrain.pretrain_config`)."""
    from monocloth_warp.training.config import with_overrides

    from .fit import configured

    config, overrides = configured(args)
    with user_input():
        return with_overrides(config, overrides)


def rank_device(device: str, local_rank: int, world_size: int, gpus: int) -> tuple[str, str]:
    """``(device, backend)`` of one torchrun rank: on CUDA rank r takes GPU r mod ``gpus``, through
    NCCL when every rank has a GPU of its own, gloo when ranks share one; gloo on the CPU."""
    if not device.startswith("cuda"):
        return device, "gloo"
    if gpus < 1:
        raise UserError(f"--device {device}: no CUDA device is visible to this process")
    return f"cuda:{local_rank % gpus}", "nccl" if world_size <= gpus else "gloo"


def _start_group(device: str) -> str:
    """Join the torchrun group when launched by torchrun (``WORLD_SIZE`` > 1); the device of this rank."""
    import torch
    import torch.distributed as dist

    checked_device(device)
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return device
    gpus = torch.cuda.device_count() if device.startswith("cuda") else 0
    device, backend = rank_device(device, int(os.environ.get("LOCAL_RANK", "0")), world_size, gpus)
    if device.startswith("cuda"):
        torch.cuda.set_device(device)
    dist.init_process_group(backend=backend)
    return device


def run(args: argparse.Namespace) -> int:
    import dataclasses

    config = resolve(args)
    quiet_warp()
    set_threads(args.threads)
    writable_output(args.out)
    import torch.distributed as dist

    from monocloth_warp.training.pretrain import Pretrainer, find_subjects

    subjects = find_subjects(args.corpus)
    config = dataclasses.replace(config, device=_start_group(config.device))
    try:
        pretrainer = Pretrainer(config, subjects, args.out, log=log_to_stderr(args.quiet))
        pretrainer.log(f"pretraining on {len(subjects)} subjects, {pretrainer.group.world} process(es)")
        pretrainer.fit(resume=args.resume)
        if pretrainer.group.rank == 0:
            print(args.out / "prior.pt")
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()
    return 0


COMMAND = Command("pretrain", "stage 1: shared networks and latent codes across a corpus of subjects",
                  add_arguments, run, __doc__, order=25)  # fmt: skip
