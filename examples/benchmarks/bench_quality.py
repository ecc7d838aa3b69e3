"""Fit quality across the subject suite: every named synthetic subject fitted with one preset, one table.

Each subject of the suite (``monocloth_warp.synth.default_subject.SUBJECT_PRESETS``: default — the
loose floral dress under hard light; tight — a printed t-shirt and jeans painted on, soft light;
skirt — a striped skirt, another body, an orbiting camera; noisy-poses — the default with perturbed
stored poses) is generated (cached, as ``monocloth synth --preset NAME`` does), then fitted with
``monocloth fit SUBJECT --preset PRESET …`` into ``OUT/<subject>/`` and evaluated there. The table
has, per subject: held-out PSNR over the whole image and over the person, SSIM, LPIPS (— without
local weights), novel-view PSNR (whole image and person), flicker, cloth Chamfer distance, the share
of cloth Gaussians inside the body and the fit's seconds; with the command, date, machine, device and
git commit. It goes to ``OUT/quality.md`` and ``OUT/quality.json``.

A subject whose run holds ``metrics.json`` is not fitted again (its row says when it was made); an
interrupted fit continues with ``--resume``. Other sessions on the machine slow the fits: the JSON
records the load average before and after each one.

    python examples/benchmarks/bench_quality.py                     # the suite, default preset, CPU
    python examples/benchmarks/bench_quality.py --subjects tight,skirt --preset fast --out runs/quality-fast
    python examples/benchmarks/bench_quality.py --device cuda --set optim.steps=3000 --out runs/quality-gpu
    python examples/benchmarks/bench_quality.py --out runs/quality --resume    # continue an interrupted fit
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import platform
import shlex
import subprocess
import sys
from pathlib import Path

from monocloth_warp.cli.fit import PRESETS, fit_unless_finished
from monocloth_warp.data.files import atomic_write_bytes
from monocloth_warp.errors import UserError
from monocloth_warp.evaluation.tables import Column, common_settings, fit_settings, markdown_table, row, write_table
from monocloth_warp.synth.default_subject import SUBJECT_PRESETS, make_default_subject, subject_preset

ROOT = Path(__file__).resolve().parents[2]
RECORD = "bench_quality.json"  # in each run folder: the load average around its fit
COLUMNS = [
    Column("held-out PSNR", ("heldout", "psnr")),
    Column("on the person", ("heldout", "psnr_masked")),
    Column("SSIM", ("heldout", "ssim"), ".4f"),
    Column("LPIPS", ("heldout", "lpips"), ".4f"),
    Column("silhouette IoU", ("heldout", "silhouette_iou"), ".3f"),
    Column("novel-view PSNR", ("novel_view", "psnr")),
    Column("novel, on the person", ("novel_view", "psnr_masked")),
    Column("flicker", ("temporal", "flicker"), ".4f"),
    Column("cloth Chamfer cm", ("cloth", "chamfer_cm")),
    Column("cloth inside the body", ("cloth", "inside_body"), ".2%"),
    Column("fit s", ("fit_seconds",), ".0f"),
]


def parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__
    )
    p.add_argument(
        "--subjects", default=",".join(SUBJECT_PRESETS), help="comma-separated subject presets (default: all)"
    )
    p.add_argument("--preset", default="default", choices=PRESETS, help="the fit's preset (default: default)")
    p.add_argument("--device", default="cpu", help="where to generate and fit: cpu (default) or cuda[:i]")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="a fit override (repeatable)")
    p.add_argument("--downscale", type=int, help="shrink the subjects' images by this factor for the fit")
    p.add_argument("--steps", type=int, help="training steps (the preset's by default)")
    p.add_argument("--seed", type=int, help="the fit's seed (the preset's by default)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads per fit (default 1; see monocloth fit)")
    p.add_argument(
        "--subject-set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="change a field of every subject's configuration, e.g. frames=60 (JSON values; repeatable)",
    )
    p.add_argument("--out", type=Path, default=Path("runs/quality"), help="folder of the runs and the table")
    p.add_argument("--resume", action="store_true", help="continue interrupted fits from their newest checkpoint")
    p.add_argument("--table-only", action="store_true", help="only tabulate the subjects already fitted")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress from the fits")
    return p.parse_args(argv)


def subject_configs(args: argparse.Namespace) -> dict:
    """Subject name → its configuration, with the ``--subject-set`` changes."""
    names = [n.strip() for n in args.subjects.split(",") if n.strip()]
    if not names:
        raise UserError("--subjects: expected at least one subject preset")
    changes = {}
    for item in args.subject_set:
        field, sep, value = item.partition("=")
        if not sep:
            raise UserError(f"--subject-set: expected FIELD=VALUE, got {item!r}")
        try:
            changes[field.strip()] = json.loads(value)
        except json.JSONDecodeError:
            changes[field.strip()] = value
    configs = {}
    for name in names:
        try:
            configs[name] = dataclasses.replace(subject_preset(name), **changes)
        except ValueError as err:
            raise UserError(f"--subjects {name}: {err}") from None
        except TypeError as err:
            raise UserError(f"--subject-set: {err}") from None
    return configs


def fit_options(args: argparse.Namespace, subject: Path) -> list[str]:
    """The ``monocloth fit`` options (without ``--out``) for one subject."""
    options = [str(subject), "--preset", args.preset, "--device", args.device, "--threads", str(args.threads)]
    for flag, value in (("--downscale", args.downscale), ("--steps", args.steps)):
        if value is not None:
            options += [flag, str(value)]
    for item in args.set:
        options += ["--set", item]
    if args.seed is not None:
        options += ["--set", f"seed={args.seed}"]
    return options


def git_commit() -> str | None:
    """The checkout's commit, with ``+dirty`` when it has uncommitted changes (None outside git)."""
    try:
        head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True, check=True)
        status = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain"], capture_output=True, text=True)
    except (OSError, subprocess.CalledProcessError):
        return None
    return head.stdout.strip() + ("+dirty" if status.stdout.strip() else "")


def machine(device: str) -> dict:
    """The machine and device the fits run on."""
    import torch

    from monocloth_warp.training.run import versions

    cpu = platform.processor() or platform.machine()
    try:
        names = [line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                 if line.startswith("model name")]  # fmt: skip
        cpu = names[0] if names else cpu
    except OSError:
        pass
    info = {"host": platform.node(), "system": platform.platform(), "cpu": cpu, "cpu_count": os.cpu_count()}
    if device.startswith("cuda") and torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(torch.device(device))
    return {**info, "device": device, **versions()}


def fit_subject(name: str, config, args: argparse.Namespace) -> dict:
    """Generate (or find) the subject and fit it unless finished; returns what its row records besides
    the metrics: the subject, and the load average around the fit (kept in the run, ``RECORD``)."""
    run = args.out / name
    log = None if args.quiet else (lambda line: print(line, file=sys.stderr))
    path = make_default_subject(config=config, device=args.device, log=log)
    before = os.getloadavg()
    if fit_unless_finished(run, fit_options(args, path), resume=args.resume, quiet=args.quiet, label=f"quality {name}"):
        load = {"before": before, "after": os.getloadavg()}
        atomic_write_bytes(run / RECORD, (json.dumps({"load_average": load}, indent=1) + "\n").encode())
    return {"subject_key": config.key(), "subject": str(path), "run": str(run)}


def run_record(name: str, args: argparse.Namespace) -> dict:
    """What a finished run's row says about it: when it finished, its settings, its load average."""
    run = args.out / name
    made = datetime.datetime.fromtimestamp((run / "metrics.json").stat().st_mtime).astimezone()
    record = {"finished": made.isoformat(timespec="seconds"), "settings": fit_settings(run)}
    if (run / RECORD).exists():
        record.update(json.loads((run / RECORD).read_text()))
    return record


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = parse(argv)
    started = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    commit = git_commit()  # the code that runs, before anything is edited during the fits
    try:
        configs = subject_configs(args)
        rows, records, settings = {}, {}, {}
        for name, config in configs.items():
            record = {"run": str(args.out / name)} if args.table_only else fit_subject(name, config, args)
            metrics_file = args.out / name / "metrics.json"
            if not metrics_file.exists():
                continue
            metrics = json.loads(metrics_file.read_text())
            rows[name] = row(metrics, COLUMNS)
            records[name] = {**record, **run_record(name, args), "lpips_note": metrics.get("lpips_note")}
            settings[name] = records[name]["settings"]
        if not rows:
            raise UserError(f"{args.out}: no fitted subject to tabulate")
    except UserError as error:
        print(f"bench_quality: {error}", file=sys.stderr)
        return 2
    command = "python examples/benchmarks/bench_quality.py " + shlex.join(argv)
    host = machine(args.device)
    md = f"Fit quality on the subject suite, `{args.preset}` preset ({common_settings(settings)}), {started}.\n\n"
    md += f"`{command.strip()}`; {host['cpu']} ({host['cpu_count']} cores)"
    md += f"{', ' + host['gpu'] if 'gpu' in host else ''}, torch {host['torch']}, Warp {host['warp']}; commit "
    md += f"`{commit}`.\n\n" + markdown_table("subject", COLUMNS, rows) + "\n"
    md += "\nHeld-out frames: the subject's last frames (poses never trained on); novel views: other cameras at them.\n"
    for name, r in records.items():
        load = r.get("load_average")
        md += f"\n- `{name}`: finished {r['finished']}"
        md += f", load average {load['before'][0]:.1f} before the fit, {load['after'][0]:.1f} after" if load else ""
    md += "\n"
    document = {
        "command": command.strip(),
        "date": started,
        "machine": host,
        "git_commit": commit,
        "preset": args.preset,
        "columns": [{"label": c.label, "metric": c.key} for c in COLUMNS],
        "rows": rows,
        "subjects": {name: {**records[name], "config": dataclasses.asdict(configs[name])} for name in rows},
    }
    paths = write_table(args.out, "quality", md, document)
    print(md)
    print(f"[quality] {paths[0]}, {paths[1]}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
