"""Benchmark Stage-1 pretraining throughput: subject-steps per second on 1 and K gloo processes.

A tiny corpus (``monocloth synth-corpus --quick``, written once into ``--corpus``) is pretrained for
``--steps`` steps with the ``fast`` preset and the cloth set fixed at step 0 (every step is a full
step: CloSim, body offsets, physics), by one process and by ``torchrun --nproc-per-node K`` (gloo on
the CPU; ``--device cuda`` runs NCCL, one GPU per process). The time is the training loop's own
(``log.jsonl``'s ``seconds``), from the end of step ``--warmup`` to the last: set-up, loading and
the first steps are left out. Both runs are made side by side in one invocation.

    python examples/benchmarks/bench_pretrain.py [--subjects 4] [--steps 12] [--procs 2] [--json PATH]

Prints a table and writes JSON (workload, device, versions, numbers).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

from monocloth_warp.data.files import atomic_write_bytes

CORPUS = ["--frames", "8", "--size", "48", "--novel-views", "0", "--quick", "--garments", "tshirt_trousers"]


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "monocloth_warp.cli", *args]


def pretrain(procs: int, corpus: Path, out: Path, steps: int, device: str) -> list[dict]:
    args = ["pretrain", str(corpus), "--out", str(out), "--preset", "fast", "--steps", str(steps), "-q",
            "--device", device, "--set", "optim.decomposition_steps=0", "--set", "optim.log_every=1",
            "--set", f"optim.checkpoint_every={steps}"]  # fmt: skip
    launch = cli(*args)
    if procs > 1:
        launch = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={procs}",
                  "-m", "monocloth_warp.cli", *args]  # fmt: skip
    subprocess.run(launch, check=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    return [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subjects", type=int, default=4, help="corpus subjects (default 4)")
    parser.add_argument("--steps", type=int, default=12, help="pretraining steps per run (default 12)")
    parser.add_argument("--warmup", type=int, default=2, help="steps left out of the timing (default 2)")
    parser.add_argument("--procs", type=int, default=2, help="processes of the distributed run (default 2)")
    parser.add_argument("--corpus", type=Path, default=Path("runs/bench_pretrain/corpus"))
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--json", type=Path, default=Path("runs/bench_pretrain/bench_pretrain.json"))
    args = parser.parse_args()
    if args.warmup >= args.steps:
        parser.error("--warmup: must be below --steps")
    corpus = ["synth-corpus", "--count", str(args.subjects), "--out", str(args.corpus), "--jobs", "2", "-q"]
    subprocess.run(cli(*corpus, *CORPUS), check=True)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for procs in (1, args.procs):
            rows = pretrain(procs, args.corpus, Path(tmp) / f"p{procs}", args.steps, args.device)
            start = next(r for r in rows if r["step"] == args.warmup)
            end = rows[-1]
            seconds = end["seconds"] - start["seconds"]
            subject_steps = (end["step"] - start["step"]) * args.subjects
            results.append({"processes": procs, "seconds": seconds, "subject_steps": subject_steps,
                            "subject_steps_per_s": subject_steps / seconds, "final_loss": end["loss"]})  # fmt: skip
    base = results[0]["subject_steps_per_s"]
    print(f"{args.subjects} subjects, {args.steps} steps ({args.warmup} warm-up), device {args.device}")
    print("| processes | timed subject-steps | seconds | subject-steps/s | speed-up |")
    print("|---|---|---|---|---|")
    for r in results:
        speedup = r["subject_steps_per_s"] / base
        print(f"| {r['processes']} | {r['subject_steps']} | {r['seconds']:.1f} | {r['subject_steps_per_s']:.2f} "
              f"| {speedup:.2f}× |")  # fmt: skip
    doc = {
        "workload": {
            "subjects": args.subjects,
            "steps": args.steps,
            "warmup": args.warmup,
            "corpus": CORPUS,
            "preset": "fast",
            "decomposition_steps": 0,
        },
        "device": args.device if args.device != "cpu" else f"cpu ({os.cpu_count()} cores, {platform.processor()})",
        "versions": {"torch": torch.__version__, "python": platform.python_version()},
        "results": results,
    }
    atomic_write_bytes(args.json, json.dumps(doc, indent=1).encode())
    print(f"JSON: {args.json}")


if __name__ == "__main__":
    main()
