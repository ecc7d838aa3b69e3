"""Stage 1 of the paper's two-stage strategy: the shared networks learned across a corpus of subjects.

Each subject is a :class:`~.trainer.Trainer` of its own (its body, template, data, pose corrections
and an avatar whose latent code ``z_i``, ``model.avatar.latent_dim`` = 64, feeds the shared
networks); the networks every avatar holds the same module of are :data:`SHARED`: the latent code's
decoder ``D_φ`` (:class:`~monocloth_warp.avatar.triplane.LatentDecoder`), the cloth classifier,
CloSim and the pose-dependent body offsets' MLP. The shading model is a light per video (two
parameters, no network): it stays per subject.

How we factor what the paper decodes from ``z_i``: the paper's shared decoders predict every
Gaussian's attributes from the triplane; ours are per-Gaussian parameters (a subject's template has
its own vertex count), learned per subject alongside, as a fit learns them. The canonical feature
that the shared networks read is the decoded triplane of ``z_i`` alone: the avatar's own planes
stay at zero during pretraining (group ``triplane`` frozen), so only the code tells subjects apart.

One pretraining step trains every subject once: each subject's step is the fit's own
(:meth:`~.trainer.Trainer.step_loss`, backward, :meth:`~.trainer.Trainer.finish_step`); the shared
networks' gradients are summed over subjects, averaged and stepped by one Adam of their own.

Distributed (``torchrun``; gloo on the CPU, NCCL on CUDA): subjects are sharded across ranks
(subject ``i`` on rank ``i mod world``, as ``DistributedSampler`` without shuffling); a subject's
latent code, Gaussians, corrections and optimiser live only on its rank; only the shared networks'
gradients are all-reduced (one flattened buffer per step, as DistributedDataParallel's buckets do;
the DDP wrapper itself needs one forward through it, while our shared networks are called from
several places of each subject's avatar). Rank 0 broadcasts its initial shared networks, writes
the checkpoints (every rank's subject states gathered) and the log; every rank resumes from them,
so ``--out`` must be on storage all nodes see.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path

import torch
import torch.distributed as dist

from monocloth_warp.errors import UserError

from .checkpoint import (
    latest_checkpoint,
    load_latest,
    remove_temporaries,
    save_atomic,
    save_checkpoint,
    write_json_atomic,
)
from .config import FitConfig, to_json, with_overrides
from .trainer import Trainer, adam_with_schedule

SHARED = ("latent_decoder", "classifier", "closim", "body_mlp")
LATENT_DIM = 64  # the paper's z_i ∈ R^64
PRIOR_FILE = "prior.pt"
PRIOR_FORMAT = "monocloth-prior"
PRIOR_VERSION = 1


def pretrain_config(config: FitConfig) -> FitConfig:
    """``config`` as a pretraining runs it: a latent code (64-d unless set) and the avatars' own
    triplanes frozen at zero (the feature is the decoded code's alone)."""
    avatar = config.model.avatar
    overrides: dict = {"optim.frozen": tuple(sorted({*config.optim.frozen, "triplane"}))}
    if avatar.latent_dim == 0:
        overrides["model.avatar.latent_dim"] = LATENT_DIM
    return with_overrides(config, overrides)


def find_subjects(corpus: str | Path) -> list[Path]:
    """The subject folders of a corpus (sorted): every folder under ``corpus`` (3 levels deep at most)
    that :func:`~monocloth_warp.data.detect_format` recognises, not descending into a subject nor into
    hidden folders (unfinished subjects) or X-Humans' ``test`` takes; an error when there is none."""
    from monocloth_warp.data import SubjectError, detect_format

    root = Path(corpus)
    if not root.is_dir():
        raise FileNotFoundError(f"corpus: no such folder: {root}")
    found: list[Path] = []

    def visit(folder: Path, depth: int) -> None:
        for child in sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".")):
            try:
                detect_format(child)
            except SubjectError:
                if depth < 3 and child.name != "test":
                    visit(child, depth + 1)
                continue
            found.append(child)

    visit(root, 1)
    if not found:
        raise UserError(f"corpus {root}: holds no subject folder (any supported layout; see monocloth synth-corpus)")
    return found


class Distributed:
    """This process's place in a ``torch.distributed`` group (or a world of one without it)."""

    def __init__(self) -> None:
        self.enabled = dist.is_available() and dist.is_initialized()
        self.rank = dist.get_rank() if self.enabled else 0
        self.world = dist.get_world_size() if self.enabled else 1

    def all_reduce_sum(self, tensor: torch.Tensor) -> torch.Tensor:
        if self.enabled:
            dist.all_reduce(tensor, op=dist.ReduceOp.SUM)
        return tensor

    def broadcast(self, tensor: torch.Tensor) -> None:
        if self.enabled:
            dist.broadcast(tensor, src=0)

    def gather(self, obj) -> list | None:
        """Every rank's ``obj`` on rank 0 (a list in rank order), None elsewhere."""
        if not self.enabled:
            return [obj]
        out = [None] * self.world if self.rank == 0 else None
        dist.gather_object(obj, out, dst=0)
        return out

    def barrier(self) -> None:
        if self.enabled:
            dist.barrier()


class Pretrainer:
    """Stage 1 on a corpus: per-subject trainers of this rank's shard around shared networks.

    Args:
        config: the fit configuration every subject is trained with (:func:`pretrain_config` is applied);
            subject ``i`` is seeded ``config.seed + i``.
        subjects: the corpus' subject folders (:func:`find_subjects`), in corpus order on every rank.
        out: the prior directory (``checkpoints/``, ``log.jsonl``, ``config.json``, ``prior.pt``).
        log: a line printer (rank 0's lines only).
    """

    def __init__(self, config: FitConfig, subjects: list[Path], out: Path, log: Callable[[str], None] = print):
        from monocloth_warp.data import load_subject

        from .run import DEFAULT_RETARGET, body_for_subject, retarget_if_needed

        self.config = pretrain_config(config)
        self.out, self.group = Path(out), Distributed()
        self.log = log if self.group.rank == 0 else (lambda _: None)
        self.names = [p.name for p in subjects]
        if len(set(self.names)) != len(self.names):  # X-Humans takes: <subject>/train/Take1, …
            self.names = [f"{i:04d}-{p.name}" for i, p in enumerate(subjects)]
        if len(subjects) < self.group.world:
            raise UserError(
                f"corpus: {len(subjects)} subjects for {self.group.world} processes; "
                "give at least one subject per process (fewer --nproc-per-node)"
            )
        self.total = len(subjects)
        self.local = list(range(self.group.rank, self.total, self.group.world))
        data = self.config.data
        self.trainers: list[Trainer] = []
        for i in self.local:
            run_dir = self.out / "subjects" / self.names[i]
            subject = load_subject(subjects[i], format=data.format, downscale=data.downscale,
                                   fov_deg=data.fov_deg, focal_px=data.focal_px)  # fmt: skip
            subject = retarget_if_needed(subject, run_dir, DEFAULT_RETARGET, self.log)
            body, options = body_for_subject(subject)
            seeded = dataclasses.replace(self.config, seed=self.config.seed + i)
            self.trainers.append(Trainer(seeded, subject, body, options, run_dir, log=self.log, external=SHARED))
        self.shared = {name: getattr(self.trainers[0].avatar, name) for name in SHARED}
        for i, trainer in zip(self.local[1:], self.trainers[1:], strict=True):
            check_networks(self.shared, trainer.avatar, f"subject {self.names[i]}")
            for name, module in self.shared.items():
                setattr(trainer.avatar, name, module)
        for p in self.shared_parameters():
            self.group.broadcast(p.data)
        groups = {name: list(module.parameters()) for name, module in self.shared.items()}
        self.optimizer, self.scheduler = adam_with_schedule(groups, self.config.optim)
        self.step, self.history, self.seconds = 0, [], 0.0

    def shared_parameters(self) -> list[torch.nn.Parameter]:
        return [p for module in self.shared.values() for p in module.parameters()]

    # ----- one step ---------------------------------------------------------------------------------

    def train_step(self) -> dict[str, float]:
        """Every subject of the corpus one step: the mean of their losses and PSNRs (all ranks)."""
        self.optimizer.zero_grad(set_to_none=True)
        logged = []
        for trainer in self.trainers:
            total, values = trainer.step_loss()
            trainer.optimizer.zero_grad(set_to_none=True)
            total.backward()
            logged.append(values)
        self._reduce_gradients()
        self.optimizer.step()
        self.scheduler.step()
        for trainer, values in zip(self.trainers, logged, strict=True):
            trainer.finish_step(values)
        self.step += 1
        # On the device: NCCL reduces CUDA tensors only.
        sums = torch.stack([torch.stack([v["total"], v["psnr"]]) for v in logged]).sum(0).detach().double()
        sums = self.group.all_reduce_sum(sums).cpu() / self.total
        return {"loss": float(sums[0]), "psnr": float(sums[1])}

    def _reduce_gradients(self) -> None:
        """Shared gradients ← their sum over every subject (all ranks) / the number of subjects.

        A parameter no subject of any rank gave a gradient (CloSim before the cloth set is fixed) keeps
        none, so Adam skips it as it does in a fit; a flag per parameter travels in the same buffer."""
        params = self.shared_parameters()
        grads = [p.grad.reshape(-1) if p.grad is not None else torch.zeros_like(p).reshape(-1) for p in params]
        flags = torch.tensor([p.grad is not None for p in params], dtype=grads[0].dtype, device=grads[0].device)
        flat = self.group.all_reduce_sum(torch.cat([*grads, flags]))
        offset = 0
        for p, flag in zip(params, flat[-len(params) :].tolist(), strict=True):
            n = p.numel()
            p.grad = (flat[offset : offset + n] / self.total).view_as(p).clone() if flag > 0 else None
            offset += n

    # ----- loop -------------------------------------------------------------------------------------

    def fit(self, resume: bool = False) -> None:
        """Pretrain to ``optim.steps``, checkpointing every ``optim.checkpoint_every`` steps and at the end,
        then write the prior (:data:`PRIOR_FILE`)."""
        cfg = self.config.optim
        checkpoints = self.out / "checkpoints"
        if self.group.rank == 0:
            for folder in (self.out, checkpoints):
                remove_temporaries(folder, self.log)
        if resume and (found := load_latest(checkpoints, self.log)) is not None:
            path, state = found
            self.load_state(state)
            self.log(f"resumed from {path} at step {self.step}")
        elif latest_checkpoint(checkpoints) is not None:
            raise UserError(
                f"{self.out}: holds the checkpoints of an earlier pretraining; continue it with --resume "
                "or give another --out"
            )
        else:
            for trainer in self.trainers:
                trainer.initialise_colours()
        if self.group.rank == 0:
            self.out.mkdir(parents=True, exist_ok=True)
            write_json_atomic(self.out / "config.json", json.loads(to_json(self.config)))
            write_json_atomic(self.out / "subjects.json", self.names)
            log_text = "".join(json.dumps(row) + "\n" for row in self.history)
            (self.out / "log.jsonl").write_text(log_text)
        start = time.perf_counter() - self.seconds
        while self.step < cfg.steps:
            row = self.train_step()
            self.seconds = time.perf_counter() - start
            if self.step % cfg.log_every == 0 or self.step == cfg.steps:
                row = {"step": self.step, "seconds": self.seconds, "subjects": self.total, **row}
                self.history.append(row)
                if self.group.rank == 0:
                    with (self.out / "log.jsonl").open("a") as f:
                        f.write(json.dumps(row) + "\n")
                self.log(f"step {self.step}/{cfg.steps}: loss {row['loss']:.4f}, PSNR {row['psnr']:.2f} dB")
            if self.step % cfg.checkpoint_every == 0 or self.step == cfg.steps:
                self.save()
        self.write_prior()

    # ----- state ------------------------------------------------------------------------------------

    def save(self) -> None:
        """Rank 0 writes ``checkpoints/step_N.pt`` with every rank's subject states."""
        states = self.group.gather({self.names[i]: _without_shared({**t.state(), "step": t.step}) for i, t in
                                    zip(self.local, self.trainers, strict=True)})  # fmt: skip
        if self.group.rank == 0:
            subjects = {name: state for part in states for name, state in part.items()}
            save_checkpoint(self.out / "checkpoints", self.step, {
                "config": to_json(self.config),
                "names": self.names,
                "subjects": subjects,
                "shared": {name: module.state_dict() for name, module in self.shared.items()},
                "optimizer": self.optimizer.state_dict(),
                "scheduler": self.scheduler.state_dict(),
                "torch_rng": torch.get_rng_state(),
                "history": self.history,
                "seconds": self.seconds,
            })  # fmt: skip
        self.group.barrier()

    def load_state(self, state: dict) -> None:
        if state["config"] != to_json(self.config) or state["names"] != self.names:
            raise UserError(
                f"{self.out}: the checkpoint was written for another configuration or corpus; resume with "
                "the same corpus and options (see config.json, subjects.json) or give another --out"
            )
        for i, trainer in zip(self.local, self.trainers, strict=True):
            trainer.load_state(_with_shared(state["subjects"][self.names[i]], state["shared"]))
            for name, module in self.shared.items():  # a regrown avatar keeps the shared modules
                setattr(trainer.avatar, name, module)
        for name, module in self.shared.items():
            module.load_state_dict(state["shared"][name])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["torch_rng"])
        self.step, self.history, self.seconds = state["step"], state["history"], state["seconds"]

    def write_prior(self) -> Path:
        """``out/prior.pt``: the shared networks, every subject's latent code and what a fit checks."""
        latents = self.group.gather({self.names[i]: t.avatar.latent.detach().cpu() for i, t in
                                     zip(self.local, self.trainers, strict=True)})  # fmt: skip
        path = self.out / PRIOR_FILE
        if self.group.rank == 0:
            codes = {name: z for part in latents for name, z in part.items()}
            avatar = self.trainers[0].avatar
            save_atomic({
                "format": PRIOR_FORMAT,
                "version": PRIOR_VERSION,
                "avatar_config": dataclasses.asdict(self.config.model.avatar),
                "pose_width": int(avatar.t_feature_influence.shape[1]),
                "networks": {name: {k: v.cpu() for k, v in m.state_dict().items()} for name, m in self.shared.items()},
                "latents": torch.stack([codes[name] for name in self.names]),
                "subjects": self.names,
                "steps": self.step,
            }, path)  # fmt: skip
            self.log(f"prior written to {path} ({self.total} subjects, {self.step} steps)")
        self.group.barrier()
        return path


def _without_shared(state: dict) -> dict:
    """A subject trainer's state without the shared networks (the checkpoint holds them once)."""
    prefixes = tuple(f"{name}." for name in SHARED)
    return {**state, "avatar": {k: v for k, v in state["avatar"].items() if not k.startswith(prefixes)}}


def _with_shared(state: dict, shared: dict[str, dict]) -> dict:
    avatar = dict(state["avatar"])
    for name, values in shared.items():
        avatar.update({f"{name}.{k}": v for k, v in values.items()})
    return {**state, "avatar": avatar}


def check_networks(shared: dict[str, torch.nn.Module], avatar, where: str) -> None:
    """An error naming ``where`` when ``avatar``'s networks do not have the shapes of ``shared``'s (a
    body model whose pose features have another width)."""
    for name, module in shared.items():
        theirs = {k: tuple(v.shape) for k, v in getattr(avatar, name).state_dict().items()}
        ours = {k: tuple(v.shape) for k, v in module.state_dict().items()}
        if theirs != ours:
            raise UserError(
                f"{where}: its {name} network has other shapes than the first subject's (another body model)"
            )
