"""With or without the Stage-1 prior: held-out PSNR of suite subjects fitted from scratch and from a prior
(the paper's NeuMan ablation, 33.18 dB without pretraining, 33.53 dB with it, on our synthetic world).

1. A corpus of ``--corpus-size`` subjects (``monocloth synth-corpus``; subject i drawn from
   (seed, i), so none is a suite subject) is pretrained for ``--pretrain-steps`` steps
   (``monocloth pretrain``, on ``--procs`` processes under torchrun when > 1).
2. Each held-out suite subject (``monocloth synth --preset NAME``: default, tight, skirt,
   noisy-poses) is fitted four ways, each evaluated on its held-out frames (``metrics.json``):
   ``scratch`` (no prior, ``--steps``), ``prior`` (fine-tuned, ``--steps``), ``prior-frozen``
   (``--freeze-prior``, ``--steps``), and ``scratch-equal-time``: no prior, as many steps as the
   time of the prior arm's fit plus this subject's share of the pretraining's time buys
   (pretraining seconds / corpus size + the prior fit's seconds, at the scratch fit's seconds per step);
   and ``prior-half`` / ``scratch-half``: fine-tuned from the prior and from scratch in half the steps
   (does the prior reach the from-scratch PSNR in half the steps?). ``--arms`` picks a subset.
3. A table of held-out PSNR (whole image and on the person) per subject and arm, with the mean gain,
   goes to ``OUT/prior_study.md`` and ``OUT/prior_study.json``.

Every stage skips what is done (a finished fit holds ``metrics.json``; the corpus and the prior resume)
so an interrupted study continues where it stopped. It has not been run in this repository yet: a
meaningful corpus (tens of subjects of 90+ frames) and default-preset fits need a GPU or hours of CPU.

    python examples/benchmarks/study_prior.py --out runs/prior_study --device cuda --procs 4
    python examples/benchmarks/study_prior.py --out runs/prior_smoke --corpus-size 4 --frames 20 \\
        --pretrain-steps 20 --steps 30 --preset fast --subjects tight      # a smoke run of the script
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
from pathlib import Path

from monocloth_warp.cli.fit import fit_unless_finished
from monocloth_warp.data.files import atomic_write_bytes

SUITE = ("default", "tight", "skirt", "noisy-poses")


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "monocloth_warp.cli", *args]


def run(command: list[str]) -> str:
    print(" ".join(command), file=sys.stderr)
    return subprocess.run(command, check=True, stdout=subprocess.PIPE, text=True).stdout.strip()


def pretrain(args, corpus: Path, prior: Path) -> float:
    """Pretrain (or resume) into ``prior``; the pretraining loop's seconds."""
    command = ["pretrain", str(corpus), "--out", str(prior), "--preset", args.preset, "--device", args.device,
               "--steps", str(args.pretrain_steps), "-q"]  # fmt: skip
    if (prior / "checkpoints").is_dir():
        command.append("--resume")
    if not (prior / "prior.pt").is_file():
        if args.procs > 1:
            run([sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={args.procs}",
                 "-m", "monocloth_warp.cli", *command])  # fmt: skip
        else:
            run(cli(*command))
    rows = (prior / "log.jsonl").read_text().splitlines()
    return json.loads(rows[-1])["seconds"]


def metrics(run_dir: Path) -> dict:
    doc = json.loads((run_dir / "metrics.json").read_text())
    return {"psnr": doc["heldout"]["psnr"], "psnr_person": doc["heldout"]["psnr_masked"],
            "fit_seconds": doc.get("fit_seconds")}  # fmt: skip


ARMS = ("scratch", "scratch-equal-time", "prior", "prior-frozen", "prior-half", "scratch-half")


def study_subject(args, name: str, prior: Path, pretrain_seconds: float) -> dict:
    """The arms of one suite subject (each skipped when finished); its row, also in OUT/NAME/result.json."""
    out = args.out
    subject = run(cli("synth", "--preset", name, "--device", args.device, "-q"))
    common = ["--preset", args.preset, "--device", args.device, *args.fit_args.split(), "--steps"]
    half = str(max(1, args.steps // 2))
    plain = {
        "scratch": [str(args.steps)],
        "prior": [str(args.steps), "--prior", str(prior)],
        "prior-frozen": [str(args.steps), "--prior", str(prior), "--freeze-prior"],
        "prior-half": [half, "--prior", str(prior)],
        "scratch-half": [half],
    }
    chosen = [a for a in plain if a in args.arms]
    if "scratch-equal-time" in args.arms:  # it is priced from the scratch and prior fits
        chosen = list(dict.fromkeys(["scratch", "prior", *chosen]))
    for arm in chosen:
        fit_unless_finished(out / name / arm, [subject, *common, *plain[arm]], resume=True, quiet=True,
                            label=f"{name} {arm}")  # fmt: skip
    result = {arm: metrics(out / name / arm) for arm in chosen}
    if "scratch-equal-time" in args.arms:
        per_step = result["scratch"]["fit_seconds"] / args.steps
        budget = pretrain_seconds / args.corpus_size + result["prior"]["fit_seconds"]
        equal_steps = max(args.steps, round(budget / per_step))
        fit_unless_finished(out / name / "scratch-equal-time", [subject, *common, str(equal_steps)], resume=True,
                            quiet=True, label=f"{name} equal-time")  # fmt: skip
        result["scratch-equal-time"] = metrics(out / name / "scratch-equal-time") | {"steps": equal_steps}
    row = {"subject": name, **result}
    atomic_write_bytes(out / name / "result.json", json.dumps(row, indent=1).encode())
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--corpus", type=Path, help="an existing corpus folder (default: OUT/corpus, synthesised)")
    parser.add_argument("--corpus-size", type=int, default=20)
    parser.add_argument("--frames", type=int, default=90, help="frames per corpus subject")
    parser.add_argument("--size", type=int, default=256, help="corpus image size")
    parser.add_argument("--pretrain-steps", type=int, default=2000)
    parser.add_argument("--steps", type=int, default=400, help="steps of each fit (the default preset's)")
    parser.add_argument("--preset", default="default")
    parser.add_argument("--fit-args", default="", help="more options of every fit, e.g. '--downscale 2'")
    parser.add_argument("--subjects", default=",".join(SUITE), help="held-out suite subjects")
    parser.add_argument("--jobs", type=int, default=1, help="suite subjects fitted at once (processes)")
    parser.add_argument("--procs", type=int, default=1, help="pretraining processes (torchrun)")
    parser.add_argument("--device", default="cpu", help="of the synthesis, the pretraining and the fits")
    parser.add_argument("--arms", default=",".join(ARMS), help=f"arms to fit (default all: {','.join(ARMS)})")
    args = parser.parse_args()
    args.arms = tuple(a for a in args.arms.split(",") if a)
    if not args.arms or set(args.arms) - set(ARMS):
        parser.error(f"--arms: expected names from {', '.join(ARMS)}, got {','.join(args.arms)!r}")
    out = args.out
    prior = out / "prior"
    if args.corpus is None:
        corpus = out / "corpus"
        run(cli("synth-corpus", "--count", str(args.corpus_size), "--out", str(corpus), "--frames", str(args.frames),
                "--size", str(args.size), "--device", args.device, "-q"))  # fmt: skip
    else:
        corpus = args.corpus
        args.corpus_size = len(json.loads((corpus / "corpus.json").read_text())["subjects"])
    pretrain_seconds = pretrain(args, corpus, prior)
    names = args.subjects.split(",")
    if args.jobs > 1 and len(names) > 1:
        # One process per subject (each a fit at a time), at most --jobs at once; their rows come back as files.
        base = [a for a in sys.argv[1:]]
        pending, running = list(names), []
        while pending or running:
            while pending and len(running) < args.jobs:
                name = pending.pop(0)
                child = [sys.executable, __file__, *base, "--subjects", name, "--jobs", "1"]
                if args.corpus is None:
                    child += ["--corpus", str(corpus)]
                running.append(subprocess.Popen(child))
            running[0].wait()
            if running[0].returncode != 0:
                raise SystemExit(f"error: {' '.join(running[0].args)} failed")
            running.pop(0)
        rows = [json.loads((out / name / "result.json").read_text()) for name in names]
    else:
        rows = [study_subject(args, name, prior, pretrain_seconds) for name in names]
    arms = [a for a in ARMS if all(a in r for r in rows)]
    lines = [f"# Prior study ({datetime.date.today()}, {args.device}, corpus {args.corpus_size}, "
             f"pretraining {args.pretrain_steps} steps in {pretrain_seconds:.0f} s)", "",
             "`" + " ".join(sys.argv) + "`", "", "held-out PSNR, whole image / on the person (dB); fit seconds", "",
             "| subject | " + " | ".join(arms) + " |", "|---" * (len(arms) + 1) + "|"]  # fmt: skip
    for row in rows:
        cells = [f"{row[a]['psnr']:.2f} / {row[a]['psnr_person']:.2f} ({row[a]['fit_seconds']:.0f} s)" for a in arms]
        lines.append(f"| {row['subject']} | " + " | ".join(cells) + " |")
    for arm in arms:
        base = "scratch" if not arm.endswith("half") else "scratch-half"
        if arm == base or base not in arms:
            continue
        gain = sum(r[arm]["psnr_person"] - r[base]["psnr_person"] for r in rows) / len(rows)
        lines.append(f"\nmean gain on the person of {arm} over {base}: {gain:+.2f} dB")
    if "prior-half" in arms and "scratch" in arms:
        gain = sum(r["prior-half"]["psnr_person"] - r["scratch"]["psnr_person"] for r in rows) / len(rows)
        lines.append(f"\nmean gain on the person of prior-half over scratch (twice its steps): {gain:+.2f} dB")
    os.makedirs(out, exist_ok=True)
    atomic_write_bytes(out / "prior_study.md", ("\n".join(lines) + "\n").encode())
    doc = {"args": vars(args) | {"out": str(out)}, "pretrain_seconds": pretrain_seconds, "rows": rows}
    atomic_write_bytes(out / "prior_study.json", json.dumps(doc, indent=1, default=str).encode())
    print("\n".join(lines))


if __name__ == "__main__":
    main()
