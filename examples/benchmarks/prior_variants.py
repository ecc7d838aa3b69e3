"""A copy of a subject with its normal and depth channels replaced, for studies of the geometry priors.

``python examples/benchmarks/prior_variants.py SUBJECT OUT KIND`` links every file of ``SUBJECT`` (a
monocloth subject) into ``OUT`` except its normals, depths and ``subject.json``, and writes:

* ``body-silhouette``: the priors a subject without an estimator gets
  (:mod:`monocloth_warp.data.geometry_priors`, from the subject's own stored poses, phenotype, masks
  and labels) — what ``monocloth prepare`` writes and a fit builds for a subject without normals;
* ``strip``: no normal or depth channel at all (as a NeuMan or frames-folder subject);
* ``normals-only`` / ``depth-only``: the subject's own normals (depths) and no depths (normals).

Read only for studies of what the priors are worth: on a synthetic subject the stored channels are
its ground truth.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np
import torch

KINDS = ("body-silhouette", "strip", "normals-only", "depth-only")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("subject", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("kind", choices=KINDS)
    args = p.parse_args(argv)

    from monocloth_warp.data import load_subject
    from monocloth_warp.data.files import depth_scale_for, encode_depth, encode_normals, write_json, write_png
    from monocloth_warp.data.geometry_priors import SOURCE, frame_priors
    from monocloth_warp.data.poses import body_poses
    from monocloth_warp.training.run import body_for_subject

    subject = load_subject(args.subject)
    doc = json.loads((args.subject / "subject.json").read_text())
    args.out.mkdir(parents=True, exist_ok=False)
    for entry in args.subject.iterdir():
        if entry.name not in ("normals", "depth", "subject.json"):
            os.symlink(entry.resolve(), args.out / entry.name)
    channels = [c for c in doc.get("channels", []) if c not in ("normals", "depths")]
    sources = {k: v for k, v in doc.get("channel_sources", {}).items() if k not in ("normals", "depths")}
    if args.kind != "strip":
        views = subject.frames
        h, w = views.height, views.width
        none_n, none_d = np.zeros((h, w, 3), np.float32), np.zeros((h, w), np.float32)
        scale = doc.get("depth", {}).get("scale") or depth_scale_for(10.0)
        if args.kind == "body-silhouette":
            body, _ = body_for_subject(subject)  # the subject's body model and shape, as a fit builds it
            pose, transl = body_poses(subject, body)

            def posed(i: int) -> torch.Tensor:
                with torch.no_grad():
                    return body(pose[i : i + 1], transl=transl[i : i + 1], check_values=False).verts[0]

            cloth_values = [subject.label_map[c] for c in subject.cloth_classes]
            masks = views.masks.numpy()
            cloth = np.isin(views.labels.numpy(), cloth_values)
            priors = frame_priors(body.template.faces, map(posed, range(len(subject))), views.Ks, views.viewmats,
                                  masks, cloth)  # fmt: skip
            source = f"study: {SOURCE}"
        else:
            source = f"study: {args.kind} of {doc.get('channel_sources', {})}"
        for i, name in enumerate(views.names):
            if args.kind == "body-silhouette":
                normals, depth = next(priors)
            else:
                normals = views.normals[i].numpy() if args.kind == "normals-only" else none_n
                depth = views.depths[i].numpy() if args.kind == "depth-only" else none_d
            write_png(args.out / "normals" / f"{name}.png", encode_normals(normals))
            write_png(args.out / "depth" / f"{name}.png", encode_depth(depth, scale))
        channels += ["normals", "depths"]
        sources |= dict.fromkeys(("normals", "depths"), source)
        doc["depth"] = {"encoding": "png16", "scale": scale, "units": "metres"}
        doc["normals"] = {"encoding": "png16", "frame": "camera"}
    doc["channels"], doc["channel_sources"] = channels, sources
    write_json(args.out / "subject.json", doc)
    print(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
