"""Fit an animatable, cloth-decoupled Gaussian avatar to a subject (default: the embedded synthetic one).

The run directory gets config.json (the resolved configuration), log.jsonl (losses and PSNR),
checkpoints/ (every --checkpoint-every steps, with optimiser and RNG state) and avatar.pt; --resume
continues an interrupted run from its newest checkpoint. --device cuda runs the same code on a GPU.

examples:
  monocloth fit                                     # the default subject, the 'default' preset, CPU
  monocloth fit --preset fast --out runs/smoke      # a smoke run in seconds
  monocloth fit path/to/subject --device cuda --preset paper --out runs/paper
  monocloth fit --out runs/default --resume         # continue where it stopped
  monocloth fit my_frames --fov 50 --device cuda     # a folder of frames without cameras.npz
  monocloth fit --set optim.steps=3000 --set loss.lpips=0.1 --no-closim   # overrides and ablations
  monocloth fit my_subject --prior runs/prior --freeze-prior   # Stage 2 from a pretrained prior
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from monocloth_warp.errors import UserError

from ._camera import add_camera_arguments, camera_options, check_camera_options
from ._command import (
    Command,
    checked_device,
    log_to_stderr,
    main,
    quiet_warp,
    set_threads,
    user_input,
    writable_output,
)

PRESETS = ("fast", "default", "paper")  # training.config.PRESETS, spelled out to keep --help light
# monocloth_warp.avatar.cloth_skinning.CLOTH_SKINNING, spelled out: --help must not import torch (a test
# keeps the two equal).
CLOTH_SKINNING = ("auto", "body", "hips")
ABLATIONS = ("no_closim", "no_temporal", "no_geometry", "no_physics", "no_pose_refinement")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "subject",
        nargs="?",
        type=Path,
        help="subject folder (any supported layout); default: the embedded synthetic subject",
    )
    p.add_argument(
        "--format",
        default=None,
        help="subject layout: auto (default), monocloth, neuman, peoplesnapshot, xhumans, frames",
    )
    p.add_argument("--preset", default="default", choices=PRESETS, help="configuration preset (default: default)")
    p.add_argument("--config", type=Path, metavar="JSON", help="a full configuration (a run's config.json)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a configuration field, e.g. optim.steps=500 (JSON values; repeatable)",
    )
    p.add_argument("--out", type=Path, default=None, help="run directory (default: runs/<subject>-<preset>)")
    p.add_argument("--resume", action="store_true", help="continue from the newest checkpoint in --out")
    p.add_argument(
        "--prior",
        type=Path,
        metavar="DIR",
        help="start the shared networks from a pretrained prior (monocloth pretrain's --out) and learn a latent code",
    )
    p.add_argument(
        "--freeze-prior", action="store_true", help="with --prior: keep the shared networks fixed (default: fine-tune)"
    )
    p.add_argument(
        "--tensorboard",
        action="store_true",
        help="also log losses and PSNR for TensorBoard (OUT/tensorboard; needs the tensorboard package)",
    )
    p.add_argument(
        "--viewer",
        nargs="?",
        type=int,
        const=10,
        metavar="N",
        help="watch the fit in the browser, updated every N steps (default 10; needs the viewer extra)",
    )
    p.add_argument("--viewer-port", type=int, default=8080, metavar="P", help="the viewer's port (default 8080)")
    p.add_argument("--device", default=None, help="cpu (default) or cuda[:i]")
    p.add_argument("--steps", type=int, help="training steps (shorthand for --set optim.steps=N)")
    p.add_argument("--downscale", type=int, help="shrink the subject's images by this integer factor")
    add_camera_arguments(p)
    p.add_argument(
        "--cloth-skinning",
        choices=CLOTH_SKINNING,
        help="body: cloth follows the body's skinning; hips: a skirt or dress hangs from the pelvis; auto "
        "(default): hips when the video's cloth labels span the gap between the thighs (a skirt or dress)",
    )
    for name in ABLATIONS:
        p.add_argument(f"--{name.replace('_', '-')}", action="store_true", help=f"ablation: {name.replace('_', ' ')}")
    p.add_argument("--no-eval", action="store_true", help="skip the evaluation at the end")
    p.add_argument(
        "--fit-test-poses",
        action="store_true",
        help="also evaluate with test-time pose fitting of held-out frames (slow on a CPU)",
    )
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        metavar="N",
        help="CPU threads, torch's and the Warp passes' split over threads (splatting, collision, shadows). "
        "Default: torch 1 (the torch ops of a step are small, so more threads mostly add spin-waiting, badly "
        "so on a busy machine) and the Warp passes on up to 2 cores ($MONOCLOTH_CPU_THREADS if set)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")


def _value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text  # a bare string such as black


def configured(args: argparse.Namespace) -> tuple:
    """The configuration ``--config`` or ``--preset`` names and the overrides of ``--set``, ``--steps``,
    ``--device`` and ``--format`` (shared by ``fit`` and ``pretrain``)."""
    from monocloth_warp.training.config import from_json, preset

    if args.config is not None:
        try:
            config = from_json(args.config.read_text())
        except FileNotFoundError:
            raise FileNotFoundError(f"--config: no such file: {args.config}") from None
        except (ValueError, TypeError) as err:
            raise UserError(f"--config {args.config}: {err}") from None
    else:
        config = preset(args.preset)
    overrides = {}
    for item in args.set:
        field, sep, value = item.partition("=")
        if not sep:
            raise UserError(f"--set: expected FIELD=VALUE, got {item!r}")
        overrides[field.strip()] = _value(value)
    if args.steps is not None:
        overrides["optim.steps"] = args.steps
    if args.device is not None:
        overrides["device"] = args.device
    if args.format is not None:
        overrides["data.format"] = args.format
    return config, overrides


def resolve(args: argparse.Namespace):
    """The :class:`~monocloth_warp.training.config.FitConfig` the options describe."""
    from monocloth_warp.training.config import with_overrides

    config, overrides = configured(args)
    if args.downscale is not None:
        overrides["data.downscale"] = args.downscale
    for key, value in camera_options(args).items():
        overrides[f"data.{key}"] = value
    if args.cloth_skinning is not None:
        overrides["model.cloth_skinning"] = args.cloth_skinning
    for name in ABLATIONS:
        if getattr(args, name):
            overrides[f"ablation.{name}"] = True
    with user_input():
        return with_overrides(config, overrides)


def run(args: argparse.Namespace) -> int:
    config = resolve(args)
    if args.freeze_prior and args.prior is None:
        raise UserError("--freeze-prior: only applies with --prior")
    if args.resume and args.out is None:
        raise UserError("--resume: give the run directory to continue with --out")
    data = config.data
    check_camera_options({"fov_deg": data.fov_deg, "focal_px": data.focal_px}, args.subject, data.format)
    quiet_warp()

    from monocloth_warp.evaluation.protocol import EvalConfig

    prior = None
    if args.prior is not None:
        from monocloth_warp.training.prior import load_prior, prior_config

        prior = load_prior(args.prior)
        config = prior_config(config, prior, freeze=args.freeze_prior)
    checked_device(config.device, "--device" if args.device is not None else "device (of the configuration)")
    set_threads(args.threads)
    name = args.subject.name if args.subject is not None else "default"
    out = args.out or Path("runs") / f"{name}-{args.preset}"
    writable_output(out, room_mb=300)  # two checkpoints, the avatar, the figures
    log = log_to_stderr(args.quiet)
    live = _live_viewer(args, log)
    evaluation = None if args.no_eval else EvalConfig(fit_test_poses=args.fit_test_poses)
    try:
        result = _fit(args, config, out, evaluation, prior, log, live)
    finally:
        if live is not None:
            live.close()
    print(result.avatar)
    return 0


def _live_viewer(args: argparse.Namespace, log):
    """The live viewer of ``--viewer N`` (started before the fit; its address on stderr), or None."""
    if args.viewer is None:
        return None
    if args.viewer < 1:
        raise UserError(f"--viewer: expected an update every N ≥ 1 steps, got {args.viewer}")
    from monocloth_warp.viewer.live import LiveFit

    live = LiveFit(args.viewer, port=args.viewer_port, log=log)
    log(f"viewer: {live.url} (updated every {args.viewer} steps)")
    return live


def _fit(args, config, out, evaluation, prior, log, live):
    from monocloth_warp.training.run import run_fit

    result = run_fit(
        args.subject,
        config,
        out,
        resume=args.resume,
        evaluation=evaluation,
        log=log,
        progress=not args.quiet,
        tensorboard=args.tensorboard,
        prior=prior,
        on_step=live,
    )
    if live is not None and sys.stdin.isatty():  # an interactive run keeps the viewer up; a script goes on
        log(f"fit done; the viewer at {live.url} shows the last snapshot until Ctrl-C")
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            pass
    return result


def fit_unless_finished(run: Path, options: Sequence[str], *, resume: bool, quiet: bool, label: str) -> bool:
    """``monocloth fit OPTIONS --out RUN`` unless ``RUN`` holds a finished, evaluated fit (``metrics.json``).

    For scripts that run several fits (``examples/ablation.py``, ``examples/benchmarks/bench_quality.py``):
    with ``resume`` an interrupted fit continues from its newest checkpoint (without it, the fit
    refuses a folder that holds one). The command is echoed on stderr as ``[LABEL] monocloth fit …``.
    Returns whether it fitted; raises :class:`UserError` when the fit fails.
    """
    if (Path(run) / "metrics.json").exists():
        return False
    command = ["fit", *options, "--out", str(run)]
    checkpoints = Path(run) / "checkpoints"
    if resume and checkpoints.is_dir() and any(checkpoints.iterdir()):
        command.append("--resume")
    if quiet:
        command.append("-q")
    print(f"[{label}] monocloth {' '.join(command)}", file=sys.stderr)
    if main(command) != 0:
        raise UserError(f"{label}: the fit failed (see above); fix it and run again to continue")
    return True


COMMAND = Command("fit", "fit an animatable avatar to a subject", add_arguments, run, __doc__, order=20)
