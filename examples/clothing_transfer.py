"""Clothing transfer between two fitted avatars (the paper's try-on figure), end to end on the CPU.

1. Generates two small synthetic subjects with :func:`make_default_subject`: "anna" (Anny at the
   default subject's phenotype) in a floral dress and "ben" (toward male, heavier, shorter) in a
   striped skirt, each turning and swinging its arms in front of an orbiting camera (cached after
   the first run).
2. Fits an avatar to each, briefly (the ``default`` preset cut to ``--steps`` steps).
3. Moves anna's dress onto ben's body (:func:`monocloth_warp.avatar.clothing_transfer.transfer_avatar`),
   refits the garment–body attachment over a few poses
   (:func:`~monocloth_warp.avatar.clothing_transfer.refit_attachment`)
   and saves the new avatar.
4. Writes ``transfer.png`` (anna | ben | ben in anna's dress, from the front and from behind at
   135°) and ``transfer.mp4`` (the three doing jumping jacks, a motion none was fitted to).

    python examples/clothing_transfer.py [--steps 200] [--size 160] [--out runs/clothing_transfer] [--device cpu]

Prints the stage times and writes them, with the transfer reports, to ``transfer.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import cv2
import numpy as np
import torch
import warp as wp

from monocloth_warp.avatar.animate import (
    framing_points,
    motion_from_spec,
    pose_frame,
    pose_from_spec,
    render_motion,
    render_views,
    subject_targets,
    truncate,
)
from monocloth_warp.avatar.clothing_transfer import RefitConfig, refit_attachment, transfer_avatar
from monocloth_warp.avatar.drive import window_half_width
from monocloth_warp.avatar.io import avatar_file, load_avatar, load_body_of, save_avatar
from monocloth_warp.avatar.views import CameraSpec, spec_cameras
from monocloth_warp.body import load_body_model
from monocloth_warp.data import load_subject
from monocloth_warp.data.files import atomic_write_bytes, write_png
from monocloth_warp.export import to_uint8_frame, write_video
from monocloth_warp.synth.default_subject import DefaultSubjectConfig, make_default_subject
from monocloth_warp.training.config import preset, with_overrides
from monocloth_warp.training.trainer import Trainer

SUBJECTS = {
    "anna": {"garment": "dress", "fabric": "floral", "skin_tone": "medium", "phenotype": None},
    "ben": {
        "garment": "skirt",
        "fabric": "stripes",
        "skin_tone": "tan",
        "phenotype": (("gender", 0.9), ("age", 0.55), ("muscle", 0.7), ("weight", 0.9), ("height", 0.35)),
    },
}
LABELS = ("anna", "ben", "ben in anna's dress")


def subject_config(name: str, size: int, frames: int) -> DefaultSubjectConfig:
    spec = dict(SUBJECTS[name])
    phenotype = spec.pop("phenotype") or DefaultSubjectConfig.phenotype
    return DefaultSubjectConfig(
        width=size, height=size, frames=frames, motion="turn_and_swing", camera="orbit", phenotype=phenotype,
        garment_spacing=0.03, substeps=5, supersample=1, texture_size=512, novel_views=0, test_fraction=0.1,
        **spec,
    )  # fmt: skip


def fit(name: str, config: DefaultSubjectConfig, steps: int, out: Path, device: str) -> Path:
    """Fit one subject (or reuse the avatar a previous run of the same settings left); returns its file."""
    path = out / name / "avatar.pt"
    settings = json.loads(json.dumps({"subject": dataclasses.asdict(config), "steps": steps}))
    done = out / name / "settings.json"
    if path.is_file() and done.is_file() and json.loads(done.read_text()) == settings:
        return path
    options = {"phenotype": dict(config.phenotype)}
    body = load_body_model("anny", **options)
    subject = load_subject(make_default_subject(config=config, device=device, log=print))
    fit_config = with_overrides(
        preset("default"),
        {
            "optim.steps": steps,
            "optim.decomposition_steps": steps // 5,
            "optim.checkpoint_every": steps,
            "device": device,
        },
    )
    trainer = Trainer(fit_config, subject, body, options, out / name / "run", log=print)
    trainer.fit()
    trainer.save_avatar(path)
    atomic_write_bytes(done, json.dumps(settings).encode())
    return path


def label(image: np.ndarray, text: str) -> np.ndarray:
    image = image.copy()
    cv2.putText(image, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (30, 30, 30), 1, cv2.LINE_AA)
    return image


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=200, help="fitting steps per subject")
    p.add_argument("--size", type=int, default=160, help="subject image size (pixels)")
    p.add_argument("--frames", type=int, default=60, help="subject frames (30 fps)")
    p.add_argument("--render-size", type=int, default=256, help="size of the figure's and video's views")
    p.add_argument("--video-frames", type=int, default=60, help="jumping-jack frames in the video")
    p.add_argument("--out", type=Path, default=Path("runs/clothing_transfer"))
    p.add_argument("--device", default="cpu")
    args = p.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    times: dict[str, float] = {}

    paths = {}
    for name in SUBJECTS:
        start = time.perf_counter()
        paths[name] = fit(name, subject_config(name, args.size, args.frames), args.steps, args.out, args.device)
        times[f"subject + fit {name}"] = time.perf_counter() - start

    start = time.perf_counter()
    anna, info_a = load_avatar(paths["anna"], args.device)
    ben, info_b = load_avatar(paths["ben"], args.device)
    body_b = load_body_of(info_b, args.device)
    dressed, result = transfer_avatar(anna, ben)
    times["transfer (bind + resolve)"] = time.perf_counter() - start
    start = time.perf_counter()
    refit = refit_attachment(dressed, body_b, info_a["window_seconds"], RefitConfig(), use_closim=info_a["closim"])
    times["refit attachment"] = time.perf_counter() - start
    subject = {"name": "ben wearing anna's dress", "fps": info_b["subject"]["fps"]}
    out_avatar = args.out / "ben_in_anna_dress.pt"
    options, window = info_b["body"]["options"], info_a["window_seconds"]
    save_avatar(out_avatar, avatar_file(dressed, "anny", options, subject, window, info_a["closim"]))

    start = time.perf_counter()
    size = (args.render_size, args.render_size)
    avatars = [(anna, load_body_of(info_a, args.device), info_a), (ben, body_b, info_b), (dressed, body_b, info_a)]
    motions = [motion_from_spec("jumping_jacks", body) for _, body, _ in avatars]
    motions = [truncate(m, min(args.video_frames, m.num_frames)) for m in motions]
    targets = [subject_targets(a, body, m.poses, m.transl) for (a, body, _), m in zip(avatars, motions, strict=True)]
    # One framing for all three (their joint reach over the motion), so that their sizes compare.
    reach = torch.cat(
        [
            framing_points(a, body, m.poses, m.transl, t)
            for (a, body, _), m, t in zip(avatars, motions, targets, strict=True)
        ]
    )
    columns = []
    for avatar, body, info in avatars:
        motion, frame = pose_from_spec("rest", body)
        half_width = window_half_width(info["window_seconds"], motion.fps)
        driven = pose_frame(avatar, body, motion, frame, half_width, use_closim=info["closim"])
        target = subject_targets(avatar, body, motion.poses, motion.transl).expand(8, 3)
        Ks, viewmats, w, h = spec_cameras(CameraSpec("orbit", 8), reach, target, size)
        views = list(render_views(driven.gaussians, Ks[[0, 3]], viewmats[[0, 3]], w, h))
        columns.append(np.concatenate([to_uint8_frame(rgb) for rgb, _ in views], axis=0))
    figure = np.concatenate([label(c, text) for c, text in zip(columns, LABELS, strict=True)], axis=1)
    write_png(args.out / "transfer.png", figure)
    times["figure"] = time.perf_counter() - start

    start = time.perf_counter()
    streams = []
    for (avatar, body, info), motion, target in zip(avatars, motions, targets, strict=True):
        Ks, viewmats, w, h = spec_cameras(CameraSpec("front"), reach, target, size)
        half_width = window_half_width(info["window_seconds"], motion.fps)
        streams.append(render_motion(avatar, body, motion, Ks, viewmats, w, h, half_width, use_closim=info["closim"]))
    frames = (
        np.concatenate([label(to_uint8_frame(f.rgb), text) for f, text in zip(row, LABELS, strict=True)], axis=1)
        for row in zip(*streams, strict=True)
    )
    write_video(args.out / "transfer.mp4", frames, 30.0, total=motions[0].num_frames)
    times["video"] = time.perf_counter() - start

    r = result.report
    report = {
        "times_s": times,
        "garment_gaussians": len(result.indices),
        "canonical": dataclasses.asdict(r),
        "posed_refit": dataclasses.asdict(refit),
        "avatar": str(out_avatar),
        "figure": str(args.out / "transfer.png"),
        "video": str(args.out / "transfer.mp4"),
    }
    atomic_write_bytes(args.out / "transfer.json", json.dumps(report, indent=1).encode())
    print(
        f"anna's dress on ben: {len(result.indices)} Gaussians; inside ben {r.inside_before:.1%} → {r.inside_after:.1%}"
    )
    print(
        f"posed refit: within {RefitConfig().margin * 1000:g} mm {refit.within_margin_before:.1%} → "
        f"{refit.within_margin_after:.1%} over {refit.steps} steps"
    )
    for stage, seconds in times.items():
        print(f"{stage:<28} {seconds:7.1f} s")
    print(f"wrote {args.out / 'transfer.png'}, {args.out / 'transfer.mp4'}, {out_avatar}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
