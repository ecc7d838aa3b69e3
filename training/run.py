"""A whole fit, as ``examples/fit_subject.py`` and ``monocloth fit`` run it: subject → body → fit → avatar.

:func:`run_fit` loads (or, with no subject given, generates and caches) the subject, retargets SMPL /
SMPL-X poses onto Anny when their model file is not here (:func:`retarget_if_needed`), builds the body
model the subject's poses are for, fits with checkpoints (resumable), and writes the avatar file into
the run directory.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch

from monocloth_warp.errors import UserError
from monocloth_warp.evaluation.protocol import EvalConfig, evaluate
from monocloth_warp.evaluation.report import summary_table

from .checkpoint import refuse_earlier_run, write_json_atomic
from .config import FitConfig
from .retarget import CACHE_FILE, SMPL_MODELS, RetargetConfig, metric_subject, retarget_subject
from .trainer import Trainer


def versions() -> dict[str, str]:
    """The versions a run was made with (written to run.json)."""
    import warp

    from monocloth_warp import __version__

    return {"monocloth_warp": __version__, "torch": torch.__version__, "warp": warp.__version__}


DEFAULT_EVALUATION = EvalConfig()
DEFAULT_RETARGET = RetargetConfig()


@dataclass(frozen=True)
class FitResult:
    run_dir: Path
    avatar: Path
    trainer: Trainer
    metrics: dict | None  # metrics.json's content (None when evaluation was skipped)


def body_for_subject(subject, device: torch.device | str = "cpu"):
    """The body model a subject's poses are for, and the ``load_body_model`` options that rebuild it.

    Anny subjects carry their phenotype (``body.shape["phenotype"]``, in Anny's order), SMPL and
    SMPL-X subjects their betas (``body.shape["betas"]``); either is baked into the canonical
    template. SMPL and SMPL-X need the user's model files, found through ``$MONOCLOTH_SMPL_DIR`` /
    ``$MONOCLOTH_SMPLX_DIR`` (machine-local paths, so environment variables rather than fit options);
    without them the ``SmplFileError`` / ``SmplxFileError`` (``FileNotFoundError``) of
    :func:`~monocloth_warp.body.load_body_model` propagates.
    """
    from monocloth_warp.body import load_body_model
    from monocloth_warp.body.anny_model import PHENOTYPES

    model = subject.body.model
    if model == "anny":
        options: dict = {}
        if "phenotype" in subject.body.shape:
            values = torch.as_tensor(subject.body.shape["phenotype"]).reshape(-1).tolist()
            if len(values) != len(PHENOTYPES):
                raise UserError(
                    f"subject {subject.name!r}: body.shape.phenotype has {len(values)} values, "
                    f"expected {len(PHENOTYPES)} ({', '.join(PHENOTYPES)})"
                )
            options["phenotype"] = dict(zip(PHENOTYPES, values, strict=True))
    elif model in ("smpl", "smplx"):
        options = {"gender": subject.body.gender}
        betas = subject.body.shape.get("betas")
        if betas is not None:
            values = torch.as_tensor(betas, dtype=torch.float64).reshape(-1)
            if not bool(torch.isfinite(values).all()):
                raise UserError(f"subject {subject.name!r}: body.shape.betas has NaN or infinite values")
            options |= {"betas": values.tolist(), "num_betas": max(10, len(values))}
        env = "MONOCLOTH_SMPL_DIR" if model == "smpl" else "MONOCLOTH_SMPLX_DIR"
        if os.environ.get(env):
            options["model_path"] = os.environ[env]
    else:
        raise UserError(f"subject {subject.name!r}: unknown body model {model!r}; expected 'anny', 'smpl' or 'smplx'")
    return load_body_model(model, device=device, **options), options


def smpl_model_file(subject) -> tuple[Path | None, str]:
    """The user's model file for a SMPL / SMPL-X subject's poses, or None and why there is none."""
    from monocloth_warp.body import smpl_model, smplx_model

    backend = smpl_model if subject.body.model == "smpl" else smplx_model
    env = backend.ENV_DIR
    try:
        return backend.find_model_file(os.environ.get(env), subject.body.gender), ""
    except FileNotFoundError:
        where = f"${env} holds no {subject.body.gender} model" if os.environ.get(env) else f"${env} unset"
        return None, f"no {'SMPL' if backend is smpl_model else 'SMPL-X'} model file: {where}"


def retarget_if_needed(subject, run_dir: Path, config: RetargetConfig, log: Callable[[str], None] = print):
    """A SMPL / SMPL-X subject whose model file is not here, retargeted onto Anny
    (:func:`~monocloth_warp.training.retarget.retarget_subject`, cached in ``run_dir/retarget.npz``);
    any other subject as it is."""
    if subject.body.model not in SMPL_MODELS:
        return subject
    path, reason = smpl_model_file(subject)
    if path is not None:
        return metric_subject(subject)  # fitted on the user's own SMPL / SMPL-X body, in metres
    log(f"subject {subject.name!r}: {subject.body.model} poses retargeted onto Anny ({reason}; {run_dir / CACHE_FILE})")
    return retarget_subject(subject, run_dir, config, log=log)


def run_fit(
    subject_path: str | Path | None,
    config: FitConfig,
    run_dir: str | Path,
    *,
    resume: bool = False,
    evaluation: EvalConfig | None = DEFAULT_EVALUATION,
    default_subject=None,
    log: Callable[[str], None] = print,
    progress: bool = True,
    tensorboard: bool = False,
    retarget: RetargetConfig | None = None,
    prior=None,
    on_step: Callable | None = None,
) -> FitResult:
    """Fit an avatar; returns the run directory, the avatar file and the trainer (for evaluation).

    Args:
        subject_path: a subject folder in any supported layout, or None for the default synthetic
            subject (generated on first use and cached; ``default_subject`` is its configuration).
        config: the resolved fit configuration.
        run_dir: where config.json, log.jsonl, checkpoints/ and avatar.pt go.
        resume: continue from the newest checkpoint in ``run_dir``.
        evaluation: how to evaluate the fit at the end (held-out frames, novel views, geometry) into
            ``run_dir/metrics.json``; None skips it.
        tensorboard: also log the training rows as TensorBoard scalars (``run_dir/tensorboard``).
        retarget: how SMPL / SMPL-X subjects without their model file are put on Anny
            (:func:`retarget_if_needed`); None: :data:`DEFAULT_RETARGET`.
        prior: a pretrained :class:`~.prior.Prior` to start the shared networks from (``config`` made
            by :func:`~.prior.prior_config`); None: a fit from scratch.
        on_step: called with the trainer after every training step (:meth:`Trainer.fit`), e.g. a live viewer.
    """
    from monocloth_warp.data import load_subject
    from monocloth_warp.synth.default_subject import DefaultSubjectConfig, make_default_subject

    run_dir = Path(run_dir)
    if subject_path is None:
        log("default subject: generating it on first use (cached afterwards) …")
        subject_path = make_default_subject(config=default_subject or DefaultSubjectConfig(), log=log)
    subject = load_subject(
        subject_path,
        format=config.data.format,
        downscale=config.data.downscale,
        fov_deg=config.data.fov_deg,
        focal_px=config.data.focal_px,
    )
    log(f"subject: {subject}")
    # Nothing of an existing run directory changes until the trainer accepts it (open_run), and a new
    # one refused before that is removed again: a refused run leaves things as they were.
    created = not run_dir.exists()
    if not resume:
        refuse_earlier_run(run_dir)  # before the retarget writes its cache there
    try:
        run_dir.mkdir(parents=True, exist_ok=True)  # the retarget's cache goes there
        subject = retarget_if_needed(subject, run_dir, retarget or DEFAULT_RETARGET, log)
        body, options = body_for_subject(subject)
        trainer = Trainer(config, subject, body, options, run_dir, log=log)
        if prior is not None:
            from .prior import apply_prior

            apply_prior(trainer.avatar, prior, body.name)
            log(f"prior: shared networks from {prior.path} ({len(prior.subjects)} subjects)")
        trainer.open_run(resume)
    except BaseException:
        if created:
            shutil.rmtree(run_dir, ignore_errors=True)
        raise
    record = {"subject": str(Path(subject_path).resolve()), **versions()}
    if prior is not None:
        record["prior"] = str(Path(prior.path).resolve())
    write_json_atomic(run_dir / "run.json", record)
    log(f"avatar: {trainer.avatar.num_gaussians} Gaussians on {config.device}; run directory {run_dir}")
    trainer.fit(resume=resume, progress=progress, tensorboard=tensorboard, on_step=on_step)
    avatar = run_dir / "avatar.pt"
    trainer.save_avatar(avatar)
    log(f"avatar written to {avatar} ({trainer.fit_seconds:.0f} s of fitting)")
    metrics = None
    if evaluation is not None:
        ab = config.ablation
        evaluation = dataclasses.replace(
            evaluation,
            window_seconds=config.data.window_seconds,
            pose_smoothing=trainer.smoothing,
            closim=evaluation.closim and not ab.no_closim,
        )
        metrics = evaluate(
            trainer.avatar,
            trainer.body,
            subject,
            run_dir,
            evaluation,
            window=0 if ab.no_temporal else trainer.window,
            corrections=trainer.corrections,
            history=trainer.history,
            fit_seconds=trainer.fit_seconds,
            selection=trainer.selection.summary(subject.frames.names) if trainer.selection.enabled else None,
            log=log,
        )
        log(summary_table(metrics))
    return FitResult(run_dir, avatar, trainer, metrics)
