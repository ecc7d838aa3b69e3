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
   (pretraining seconds / corpus size + the prior fit's seconds, at the scratch fit's seconds per step).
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--corpus-size", type=int, default=20)
    parser.add_argument("--frames", type=int, default=90, help="frames per corpus subject")
    parser.add_argument("--size", type=int, default=256, help="corpus image size")
    parser.add_argument("--pretrain-steps", type=int, default=2000)
    parser.add_argument("--steps", type=int, default=800, help="steps of each fit (the default preset's)")
    parser.add_argument("--preset", default="default")
    parser.add_argument("--subjects", default=",".join(SUITE), help="held-out suite subjects")
    parser.add_argument("--procs", type=int, default=1, help="pretraining processes (torchrun)")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    out = args.out
    corpus, prior = out / "corpus", out / "prior"
    run(cli("synth-corpus", "--count", str(args.corpus_size), "--out", str(corpus), "--frames", str(args.frames),
            "--size", str(args.size), "-q"))  # fmt: skip
    pretrain_seconds = pretrain(args, corpus, prior)
    common = ["--preset", args.preset, "--device", args.device, "--steps", str(args.steps)]
    rows = []
    for name in args.subjects.split(","):
        subject = run(cli("synth", "--preset", name, "-q"))
        arms = {
            "scratch": [],
            "prior": ["--prior", str(prior)],
            "prior-frozen": ["--prior", str(prior), "--freeze-prior"],
        }
        for arm, extra in arms.items():
            fit_unless_finished(out / name / arm, [subject, *common, *extra], resume=True, quiet=True, label=arm)
        result = {arm: metrics(out / name / arm) for arm in arms}
        per_step = result["scratch"]["fit_seconds"] / args.steps
        budget = pretrain_seconds / args.corpus_size + result["prior"]["fit_seconds"]
        equal = [subject, *common[:-1], str(max(args.steps, round(budget / per_step)))]
        fit_unless_finished(out / name / "scratch-equal-time", equal, resume=True, quiet=True, label="equal-time")
        result["scratch-equal-time"] = metrics(out / name / "scratch-equal-time")
        rows.append({"subject": name, **result})
    arms = ("scratch", "scratch-equal-time", "prior", "prior-frozen")
    lines = [f"# Prior study ({datetime.date.today()}, {args.device}, corpus {args.corpus_size}, "
             f"pretraining {args.pretrain_steps} steps in {pretrain_seconds:.0f} s)", "",
             "`" + " ".join(sys.argv) + "`", "", "held-out PSNR, whole image / on the person (dB)", "",
             "| subject | " + " | ".join(arms) + " |", "|---" * (len(arms) + 1) + "|"]  # fmt: skip
    for row in rows:
        cells = [f"{row[a]['psnr']:.2f} / {row[a]['psnr_person']:.2f}" for a in arms]
        lines.append(f"| {row['subject']} | " + " | ".join(cells) + " |")
    gain = sum(r["prior"]["psnr"] - r["scratch"]["psnr"] for r in rows) / len(rows)
    lines += ["", f"mean gain of the prior over scratch at equal steps: {gain:+.2f} dB"]
    os.makedirs(out, exist_ok=True)
    atomic_write_bytes(out / "prior_study.md", ("\n".join(lines) + "\n").encode())
    doc = {"args": vars(args) | {"out": str(out)}, "pretrain_seconds": pretrain_seconds, "rows": rows}
    atomic_write_bytes(out / "prior_study.json", json.dumps(doc, indent=1, default=str).encode())
    print("\n".join(lines))


if __name__ == "__main__":
    main()
