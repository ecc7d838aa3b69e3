"""Generate a synthetic subject: an Anny body in a simulated garment, ray-cast with full ground truth.

Without options this builds the embedded default subject (cached under $MONOCLOTH_CACHE_DIR,
default ~/.cache/monocloth_warp; instant the second time) and prints its folder. --preset starts
from a named subject of the suite instead (default, tight, skirt, noisy-poses; see
docs/subject_format.md). Options change the configuration (monocloth_warp.synth.DefaultSubjectConfig);
--config reads fields from JSON (field names as keys) over the preset's, and options given on the
command line override both.

examples:
  monocloth synth                                   # the default subject; prints its folder
  monocloth synth --preset tight --contact-sheet runs/tight.png   # t-shirt and jeans, soft light
  monocloth synth --preset skirt --frames 60 --show-config        # a preset with a field changed
  monocloth synth --out runs/small --size 256 --frames 60 --camera orbit
  monocloth synth --pose-noise 0.05 --transl-noise 0.02   # perturbed stored poses (clean ones in *_gt)
  monocloth synth --config subject.json --contact-sheet runs/sheet.png
  monocloth synth --show-config                     # print the resolved configuration as JSON
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from monocloth_warp.errors import UserError

from ._command import Command, checked_device, log_to_stderr, quiet_warp, writable_output

# Option → config field, for the options that map one to one.
_FIELDS = {
    "width": "width",
    "height": "height",
    "frames": "frames",
    "fps": "fps",
    "motion": "motion",
    "garment": "garment",
    "fabric": "fabric",
    "spacing": "garment_spacing",
    "substeps": "substeps",
    "camera": "camera",
    "distance": "camera_distance",
    "fov": "fov_y_deg",
    "pose_noise": "pose_noise",
    "transl_noise": "transl_noise",
    "skin_tone": "skin_tone",
    "seed": "seed",
    "supersample": "supersample",
    "shadows": "shadow_samples",
    "texture_size": "texture_size",
    "ambient": "ambient",
    "light": "light",
    "novel_views": "novel_views",
    "test_fraction": "test_fraction",
}


# The choices are spelled out here rather than imported, so that `monocloth --help` does not load
# torch; DefaultSubjectConfig validates them (and the tests check that these lists stay complete).
MOTIONS = ("walk_turn", "walk_circle", "walk_turn_long", "walk", "turn_and_swing")
CAMERAS = ("static", "orbit", "handheld")
GARMENTS = ("dress", "skirt", "tshirt_trousers")
FABRICS = ("floral", "stripes", "checks")
SKIN_TONES = ("light", "medium", "tan", "brown", "dark")
PRESETS = ("default", "tight", "skirt", "noisy-poses")


def add_arguments(p: argparse.ArgumentParser) -> None:
    out = p.add_argument_group("output")
    out.add_argument("--out", type=Path, help="write the subject here instead of the cache")
    out.add_argument("--overwrite", action="store_true", help="replace what --out holds")
    out.add_argument("--contact-sheet", type=Path, metavar="PNG", help="also write a contact sheet of the subject")
    out.add_argument(
        "--preset",
        default="default",
        metavar="NAME",
        help=f"a subject of the suite: {', '.join(PRESETS)} (default: default)",
    )
    out.add_argument("--config", type=Path, metavar="JSON", help="configuration file (DefaultSubjectConfig fields)")
    out.add_argument("--show-config", action="store_true", help="print the resolved configuration and exit")
    out.add_argument("--device", default="cpu", help="where to simulate and ray-cast: cpu (default) or cuda[:i]")
    out.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")

    img = p.add_argument_group("video")
    img.add_argument("--size", type=int, metavar="PX", help="square image size (sets --width and --height)")
    img.add_argument("--width", type=int, metavar="PX")
    img.add_argument("--height", type=int, metavar="PX")
    img.add_argument("--frames", type=int, help="frames from the start of the motion")
    img.add_argument("--fps", type=float)
    img.add_argument(
        "--motion",
        metavar="NAME",
        help=f"one of {', '.join(MOTIONS)} (default walk_turn; a straight walk leaves a static camera: use orbit)",
    )
    img.add_argument("--camera", metavar="KIND", help="static (default: a tripod), orbit or handheld")
    img.add_argument("--distance", type=float, metavar="M", help="camera distance (grown until the subject fits)")
    img.add_argument("--fov", type=float, metavar="DEG", help="vertical field of view")
    img.add_argument("--novel-views", type=int, metavar="N", help="novel-view cameras per test frame")
    img.add_argument("--test-fraction", type=float, metavar="F", help="share of frames held out at the end")

    subject = p.add_argument_group("subject")
    subject.add_argument(
        "--garment",
        metavar="NAME",
        help=f"one of {', '.join(GARMENTS)} (default dress; tshirt_trousers are painted on)",
    )
    subject.add_argument("--fabric", metavar="NAME", help=f"one of {', '.join(FABRICS)} (default floral)")
    subject.add_argument("--spacing", type=float, metavar="M", help="garment edge length (0.02: ~6k vertices)")
    subject.add_argument("--substeps", type=int, help="cloth-solver substeps per frame")
    subject.add_argument("--phenotype", metavar="NAME=V,...", help="Anny phenotypes, e.g. gender=0.8,height=0.4")
    subject.add_argument("--skin-tone", metavar="TONE", help=f"one of {', '.join(SKIN_TONES)} (default medium)")
    subject.add_argument("--pose-noise", type=float, metavar="RAD", help="σ of noise on the stored joint rotations")
    subject.add_argument("--transl-noise", type=float, metavar="M", help="σ of noise on the stored root translation")
    subject.add_argument("--seed", type=int)

    quality = p.add_argument_group("render quality")
    quality.add_argument("--supersample", type=int, metavar="S", help="S×S colour rays per pixel")
    quality.add_argument("--shadows", type=int, metavar="N", help="shadow rays per shaded point (0: none)")
    quality.add_argument("--texture-size", type=int, metavar="PX", help="body texture side")
    quality.add_argument("--ambient", type=float, metavar="I", help="ambient light intensity (default 0.3)")
    quality.add_argument("--light", type=float, metavar="I", help="directional light intensity (default 0.85)")


def _phenotype(text: str) -> dict[str, float]:
    values = {}
    for item in text.split(","):
        name, sep, value = item.partition("=")
        try:
            values[name.strip()] = float(value)
        except ValueError:
            sep = ""
        if not sep:
            raise UserError(f"--phenotype: expected NAME=VALUE pairs separated by commas, got {item!r}")
    return values


def _file_config(path: Path, fields: set[str]) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"--config: no such file: {path}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise UserError(f"--config {path}: not a readable JSON file ({err})") from None
    if not isinstance(doc, dict):
        raise UserError(f"--config {path}: expected a JSON object of configuration fields")
    unknown = sorted(set(doc) - fields)
    if unknown:
        raise UserError(f"--config {path}: unknown fields {unknown}; expected some of {sorted(fields)}")
    return doc


def resolve(args: argparse.Namespace):
    """The :class:`~monocloth_warp.synth.DefaultSubjectConfig` the options describe."""
    from monocloth_warp.synth.default_subject import DefaultSubjectConfig, subject_preset

    fields = {f.name for f in dataclasses.fields(DefaultSubjectConfig)}
    try:
        values = dataclasses.asdict(subject_preset(args.preset))
    except ValueError as err:
        raise UserError(f"--preset: {err}".replace("subject preset: ", "")) from None
    if args.config is not None:
        values.update(_file_config(args.config, fields))
    if args.size is not None:
        values["width"] = values["height"] = args.size
    for option, field in _FIELDS.items():
        if getattr(args, option) is not None:
            values[field] = getattr(args, option)
    phenotype = dict(values["phenotype"])
    if args.phenotype is not None:
        phenotype.update(_phenotype(args.phenotype))
    values["phenotype"] = tuple(phenotype.items())
    try:
        return DefaultSubjectConfig(**values)
    except ValueError as err:
        # Name the option the user typed rather than the dataclass field.
        message = str(err)
        for option, field in (("phenotype", "phenotype"), *_FIELDS.items()):
            message = message.replace(f"DefaultSubjectConfig.{field}:", f"--{option.replace('_', '-')}:")
        raise UserError(message) from None


def run(args: argparse.Namespace) -> int:
    config = resolve(args)
    if args.show_config:
        print(json.dumps({**dataclasses.asdict(config), "phenotype": dict(config.phenotype)}, indent=1))
        return 0
    if args.overwrite and args.out is None:
        raise UserError("--overwrite: only applies with --out (the cache is keyed by the configuration)")
    checked_device(args.device)
    writable_output(args.out, room_mb=100)
    writable_output(args.contact_sheet, "--contact-sheet")
    quiet_warp()
    from monocloth_warp.data import contact_sheet, load_subject
    from monocloth_warp.synth.default_subject import make_default_subject

    log = log_to_stderr(args.quiet)
    try:
        path = make_default_subject(args.out, config, device=args.device, overwrite=args.overwrite, log=log)
    except FileExistsError as err:  # the library's advice names its keyword; here it is the option
        raise FileExistsError(str(err).replace("pass overwrite=True", "pass --overwrite")) from None
    if args.contact_sheet is not None:
        contact_sheet(load_subject(path), path=args.contact_sheet)
        log(f"contact sheet: {args.contact_sheet}")
    print(path)
    sys.stdout.flush()
    return 0


COMMAND = Command("synth", "generate a synthetic subject (the embedded default, or a variant)", add_arguments, run,
                  __doc__, order=10)  # fmt: skip
