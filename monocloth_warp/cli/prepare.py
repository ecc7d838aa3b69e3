"""Prepare a subject from a person's own video (or a folder of frames): person masks, cameras, an
Anny body fitted to every frame, cloth label maps, a train/test split, and a contact sheet to check
by eye (SUBJECT/prepare/contact_sheet.png). Then `monocloth fit SUBJECT` fits an avatar to it.

Person masks and landmarks come from MediaPipe Pose (the `video` extra; see the README). Every
stage can take the user's own files instead: --masks, --landmarks, --cameras, --poses, --labels.
The focal length: --focal or --fov, else the images' EXIF 35 mm equivalent, else a phone's 26 mm.
The camera is still unless --camera-motion rotation (a turning handheld camera, estimated from the
background); a camera that moves around the person needs --cameras (e.g. from COLMAP).

examples:
  monocloth prepare clip.mp4 --out subjects/me                # then: monocloth fit subjects/me
  monocloth prepare frames/ --out subjects/me --fov 60 --stride 2 --max-frames 150
  monocloth prepare clip.mp4 --out subjects/me --garment dress --size 384
  monocloth prepare clip.mp4 --out subjects/me --masks my_masks/ --poses my_poses.npz
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ._camera import add_camera_arguments
from ._command import Command, log_to_stderr, quiet_warp, user_input, writable_output


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", type=Path, help="a video file (mp4, mov, …) or a folder of images")
    p.add_argument("--out", type=Path, required=True, metavar="SUBJECT", help="the subject folder to write")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    p.add_argument("--stride", type=int, default=1, help="keep every N-th frame (default 1)")
    p.add_argument("--max-frames", type=int, help="keep at most this many frames (after --stride)")
    p.add_argument("--size", type=int, default=540, metavar="PX", help="long side of the frames (default 540)")
    p.add_argument("--fps", type=float, help="frame rate of a folder of images (default 30) or of the video")
    add_camera_arguments(p)
    p.add_argument(
        "--camera-motion",
        choices=("static", "rotation"),
        default="static",
        help="static (default): a still camera; rotation: a turning handheld camera, estimated from the background",
    )
    p.add_argument("--garment", choices=("separates", "dress", "skirt"), default="separates",
                   help="what the person wears: separates (default: top and bottom), dress or skirt")  # fmt: skip
    p.add_argument("--test-fraction", type=float, default=0.2, help="last fraction of frames held out (default 0.2)")
    p.add_argument("--mask-smoothing", type=float, default=0.15, help="weight of each neighbour frame (default 0.15)")
    p.add_argument("--body-iterations", type=int, help="iterations of the body fit (default 220)")
    p.add_argument("--masks", type=Path, metavar="DIR", help="person masks: DIR/<frame>.png, >= 128 is the person")
    p.add_argument(
        "--landmarks", type=Path, metavar="FILE", help="landmarks .npz (a prepared subject's prepare/landmarks.npz)"
    )
    p.add_argument(
        "--cameras", type=Path, metavar="FILE", help="cameras .npz: K [N, 3, 3], viewmats [N, 4, 4] (world→camera)"
    )
    p.add_argument(
        "--poses", type=Path, metavar="FILE", help="Anny poses .npz: pose [N, 104, 3, 3], transl [N, 3], phenotype [6]"
    )
    p.add_argument("--labels", type=Path, metavar="DIR", help="label maps DIR/<frame>.png in the default label map")
    p.add_argument(
        "--no-geometry-priors",
        action="store_true",
        help="write no normal and depth priors (default: from the fitted body and the inflated silhouette)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from monocloth_warp.prepare import PrepareOptions, prepare_subject
    from monocloth_warp.prepare.bodyfit import BodyFitConfig

    writable_output(args.out)
    quiet_warp()
    with user_input():
        fit = BodyFitConfig()
        if args.body_iterations is not None:
            fit = dataclasses.replace(fit, iterations=args.body_iterations)
        options = PrepareOptions(
            stride=args.stride,
            max_frames=args.max_frames,
            size=args.size,
            fps=args.fps,
            fov_deg=args.fov,
            focal_px=args.focal,
            camera_motion=args.camera_motion,
            mask_smoothing=args.mask_smoothing,
            garment=args.garment,
            test_fraction=args.test_fraction,
            masks_dir=args.masks,
            landmarks_file=args.landmarks,
            cameras_file=args.cameras,
            poses_file=args.poses,
            labels_dir=args.labels,
            geometry_priors=not args.no_geometry_priors,
            body_fit=fit,
            overwrite=args.overwrite,
        )
    path = prepare_subject(args.source, args.out, options, log=log_to_stderr(args.quiet))
    print(path)
    return 0


COMMAND = Command("prepare", "prepare a subject from a person's own video", add_arguments, run, __doc__, order=15)
