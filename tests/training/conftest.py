"""A tiny synthetic subject for trainer tests: Anny turning, a 'shirt' that is a shell around the torso."""

from __future__ import annotations

import pytest
import torch

from monocloth_warp.avatar.posing import vertex_normals
from monocloth_warp.body import builtin_motion
from monocloth_warp.data import load_subject
from monocloth_warp.data.cameras import CameraPath
from monocloth_warp.data.subject import Body
from monocloth_warp.data.synth import SynthConfig, SynthMesh, synthesize_subject

FRAMES, SIZE = 10, 48


@pytest.fixture(scope="session")
def tiny_subject(anny_star, tmp_path_factory):
    body = anny_star
    motion = builtin_motion("turn_and_swing", body, duration=FRAMES / 30)
    pose, transl = motion.poses[:FRAMES], motion.transl[:FRAMES]
    _, verts = body.forward(pose, transl=transl)
    tpl = body.template
    y = tpl.verts[:, 1]
    torso = (y > -0.15) & (y < 0.45) & (tpl.part_labels == 0) & (tpl.verts[:, 0].abs() < 0.2)
    faces = tpl.faces[torso[tpl.faces].all(1)]
    used = torch.unique(faces)
    remap = torch.full((tpl.num_verts,), -1)
    remap[used] = torch.arange(len(used))
    shell = (verts + 0.015 * vertex_normals(verts, tpl.faces))[:, used]
    skin = torch.tensor([0.8, 0.6, 0.5]).expand(tpl.num_verts, 3).clone()
    stripes = 0.5 + 0.4 * torch.sin(30 * shell[0][:, 1:2] + torch.tensor([0.0, 2.0, 4.0]))
    meshes = [
        SynthMesh("body", "body", verts, tpl.faces, vertex_colors=skin),
        SynthMesh("garment", "upper_garment", shell, remap[faces], vertex_colors=stripes),
    ]
    config = SynthConfig(width=SIZE, height=SIZE, camera=CameraPath("static", distance=2.6, height=0.1))
    path = tmp_path_factory.mktemp("tiny") / "subject"
    synthesize_subject(
        path, meshes, config, poses={"pose": pose.numpy(), "transl": transl.numpy()}, body=Body("anny", {})
    )
    return load_subject(path)
