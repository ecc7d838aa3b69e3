"""Ablations of the fit, as in the paper's Table 3: the full model against each part switched off.

Each variant is one ``monocloth fit`` run with an ablation flag, in its own folder under ``--out``:

    full          the full model
    no_closim     no CloSim offsets: LBS only (the paper's "w/o Δ*")
    no_temporal   CloSim sees the current frame only (the paper's "w/o temporal")
    no_geometry   no normal/depth/silhouette losses (the paper's "w/o L_geo")
    no_physics    no stretch, bending, collision or inertia terms (ours)
    no_shading    one colour per Gaussian, no Lambert shading or shadows (ours; on in the default preset)
    garment       with a garment mesh of its own, simulated (ours; off in the presets)
    flow          with the optical-flow term, λ = 10 (ours; off in the presets)
    densify       with densification and pruning, every 100 steps from 100 to 500, at most +25 % (ours;
                  off in the presets)
    selection     with model selection on 6 held-back training frames (ours; off in the presets)
    prior         with the Stage-1 prior of ``--prior DIR`` (``monocloth pretrain``), fine-tuned: the
                  paper's "w/o pretraining" row seen from the other side (the presets fit from scratch);
                  run only when ``--prior`` is given

and the table compares their held-out-frame and novel-view metrics (white background, the paper's
protocol), the cloth geometry error and the fit time. The table goes to ``ablation.md`` and
``ablation.json`` in ``--out``. Runs are resumable: a variant whose ``metrics.json`` exists is read,
not refitted; an interrupted one continues from its newest checkpoint.

    python examples/ablation.py                              # default subject, default preset, CPU
    python examples/ablation.py --preset fast --out runs/ablation-fast
    python examples/ablation.py path/to/subject --device cuda --preset paper --out runs/ablation-paper
    python examples/ablation.py --full-from runs/default     # reuse a finished full run
    python examples/ablation.py --prior runs/prior           # adds the row with the Stage-1 prior

Extra ``monocloth fit`` options go after ``--``, e.g. ``-- --set optim.steps=600``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from monocloth_warp.cli.fit import fit_unless_finished
from monocloth_warp.errors import UserError
from monocloth_warp.evaluation.tables import Column, common_settings, fit_settings, markdown_table, metric, write_table

VARIANTS = {
    "full": ("Ours (full)", []),
    "no_closim": ("w/o Δ* (LBS only)", ["--no-closim"]),
    "no_temporal": ("w/o temporal", ["--no-temporal"]),
    "no_geometry": ("w/o L_geo", ["--no-geometry"]),
    "no_physics": ("w/o physics terms", ["--no-physics"]),
    "no_shading": ("w/o shading (one colour per Gaussian)", ["--set", "model.avatar.shading.model=none"]),
    "garment": ("with a garment mesh", ["--set", "model.garment.layer=garment"]),
    "flow": ("with optical flow", ["--set", "loss.flow=10"]),
    "densify": (
        "with densification",
        [
            *("--set", "optim.densify.every=100", "--set", "optim.densify.start=100"),
            *("--set", "optim.densify.stop=500", "--set", "optim.densify.max_added=0.25"),
        ],
    ),
    "selection": ("with model selection", ["--set", "optim.validation_frames=6"]),
    "no_pose_smoothing": ("w/o pose smoothing (the stored poses as they are)", ["--set", "data.pose_smoothing=0"]),
    # the same fit as full on a dress or skirt (the template auto picks the base mesh there): run it on
    # a subject whose clothing follows the body
    "base_template": (
        "w/o the upsampled template for clothing that follows the body",
        ["--set", "model.upsampled=false"],
    ),
    "prior": ("with Stage-1 pretraining (--prior, fine-tuned)", []),  # + --prior DIR (run_variant)
}
COLUMNS = [
    Column("PSNR ↑", ("heldout", "psnr"), ".2f", True),
    Column("SSIM ↑", ("heldout", "ssim"), ".4f", True),
    Column("LPIPS ↓", ("heldout", "lpips"), ".4f", False),
    Column("masked PSNR ↑", ("heldout", "psnr_masked"), ".2f", True),
    Column("silhouette IoU ↑", ("heldout", "silhouette_iou"), ".3f", True),
    Column("novel PSNR ↑", ("novel_view", "psnr"), ".2f", True),
    Column("novel SSIM ↑", ("novel_view", "ssim"), ".4f", True),
    Column("flicker ↓", ("temporal", "flicker"), ".4f", False),
    Column("cloth Chamfer cm ↓", ("cloth", "chamfer_cm"), ".2f", False),
    Column("fit s", ("fit_seconds",), ".0f", None),
]


def parse(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    extra: list[str] = []
    if "--" in argv:
        cut = argv.index("--")
        argv, extra = argv[:cut], argv[cut + 1 :]
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__
    )
    p.add_argument("subject", nargs="?", help="subject folder (default: the embedded synthetic subject)")
    p.add_argument("--preset", default="default", choices=["fast", "default", "paper"])
    p.add_argument("--out", default="runs/ablation", help="folder of the runs and the table")
    p.add_argument("--device", default="cpu")
    p.add_argument(
        "--variants",
        nargs="+",
        choices=list(VARIANTS),
        help="which runs (default: all; prior only with --prior)",
    )
    p.add_argument("--prior", type=Path, help="a Stage-1 prior folder (monocloth pretrain) for the prior variant")
    p.add_argument(
        "--seeds",
        nargs="+",
        type=int,
        default=[0],
        help="fit each variant once per seed (folders VARIANT, VARIANT-seed1, …); the table shows means "
        "and, with several seeds, PSNR ± half the range",
    )
    p.add_argument("--full-from", type=Path, help="a finished full run to reuse as seed 0 (its folder is copied)")
    p.add_argument("--table-only", action="store_true", help="only tabulate the runs already finished")
    p.add_argument("-q", "--quiet", action="store_true")
    args = p.parse_args(argv)
    if args.variants is None:
        args.variants = [n for n in VARIANTS if n != "prior" or args.prior is not None]
    if "prior" in args.variants and args.prior is None:
        p.error("--variants prior: needs --prior DIR (a folder written by monocloth pretrain)")
    return args, extra


def run_dir(out: Path, name: str, seed: int) -> Path:
    return out / (name if seed == 0 else f"{name}-seed{seed}")


def run_variant(name: str, seed: int, args: argparse.Namespace, extra: list[str]) -> Path:
    run = run_dir(Path(args.out), name, seed)
    if name == "full" and seed == 0 and args.full_from is not None and not (run / "metrics.json").exists():
        if not (args.full_from / "metrics.json").exists():
            raise UserError(f"--full-from {args.full_from}: no metrics.json there (is the run finished?)")
        shutil.copytree(args.full_from, run, dirs_exist_ok=True)
        return run
    options = [*([args.subject] if args.subject else []), "--preset", args.preset, "--device", args.device]
    options += [*VARIANTS[name][1], *(["--prior", str(args.prior)] if name == "prior" else [])]
    options += [*extra, *(["--set", f"seed={seed}"] if seed != 0 else [])]
    fit_unless_finished(run, options, resume=True, quiet=args.quiet, label=f"ablation {name}, seed {seed}")
    return run


def summarise(runs: list[dict]) -> tuple[dict, float | None]:
    """Mean of each column over a variant's seeds (None where any is missing), and PSNR's half range."""
    means = {}
    for c in COLUMNS:
        values = [metric(m, c.path) for m in runs]
        means[c.key] = None if any(v is None for v in values) else sum(values) / len(values)
    psnrs = [metric(m, ("heldout", "psnr")) for m in runs]
    spread = None if len(runs) < 2 or None in psnrs else (max(psnrs) - min(psnrs)) / 2
    return means, spread


def table(rows: dict[str, dict], spreads: dict[str, float | None]) -> str:
    """A markdown table like the paper's Table 3 (means over seeds); the best of each metric column in bold."""
    suffixes = {VARIANTS[n][0]: {"heldout.psnr": f" ± {s:.2f}"} for n, s in spreads.items() if s is not None}
    named = {VARIANTS[name][0]: values for name, values in rows.items()}
    return markdown_table("Method", COLUMNS, named, mark_best=True, suffixes=suffixes)


def main(argv: list[str] | None = None) -> int:
    args, extra = parse(sys.argv[1:] if argv is None else argv)
    out = Path(args.out)
    try:
        runs, settings = {}, {}
        for name in args.variants:
            for seed in args.seeds:
                run = run_dir(out, name, seed) if args.table_only else run_variant(name, seed, args, extra)
                if (run / "metrics.json").exists():
                    runs.setdefault(name, {})[seed] = json.loads((run / "metrics.json").read_text())
                    settings[f"{name}/seed{seed}"] = fit_settings(run)
        if not runs:
            raise UserError(f"{out}: no finished run to tabulate")
    except UserError as error:
        print(f"ablation: {error}", file=sys.stderr)
        return 2
    rows, spreads = {}, {}
    for name, by_seed in runs.items():
        rows[name], spreads[name] = summarise(list(by_seed.values()))
    full = rows.get("full", {}).get("heldout.psnr")
    beaten = {}
    for name, metrics in rows.items():
        if name != "full" and full is not None and metrics["heldout.psnr"] is not None:
            beaten[name] = full > metrics["heldout.psnr"]
    subject = next(iter(next(iter(runs.values())).values())).get("subject")
    described = common_settings(settings)
    seeds = sorted({seed for by_seed in runs.values() for seed in by_seed})
    seeded = f"seed {seeds[0]}" if len(seeds) == 1 else f"seeds {', '.join(map(str, seeds))}, means"
    md = f"Ablations on subject `{subject}` ({described}; {seeded}); "
    md += "held-out frames unless marked novel.\n\n"
    md += table(rows, spreads) + "\n"
    if beaten:
        verdicts = ", ".join(f"{name} {'yes' if above else 'NO'}" for name, above in beaten.items())
        md += f"\nFull model's held-out PSNR above: {verdicts}\n"
    result = {
        "subject": subject,
        "preset": args.preset,
        "extra_options": extra,
        "settings": settings,
        "columns": [{"label": c.label, "metric": c.key} for c in COLUMNS],
        "rows": rows,
        "heldout_psnr_half_range": spreads,
        "per_seed": {
            name: {str(seed): {c.key: metric(m, c.path) for c in COLUMNS} for seed, m in by_seed.items()}
            for name, by_seed in runs.items()
        },
        "full_beats_heldout_psnr": beaten,
    }
    paths = write_table(out, "ablation", md, result)
    print(md)
    print(f"[ablation] {paths[0]}, {paths[1]}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
