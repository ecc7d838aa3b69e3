"""A garment worn by a body model: the body described for the garment builders, the pose garments are
built in, the garment's skinning, and its simulation by the XPBD solver along a motion.

Shared by the synthetic-video studio (:mod:`monocloth_warp.synth.dressing`, which dresses a body for a
video) and by the avatar (:mod:`monocloth_warp.avatar.garment`, whose fitted garment is simulated
over the video's motion and over any new one):

* :func:`build_pose` — the canonical star with the arms raised, so that no hand hangs where a
  skirt's rings go; simulations start from it;
* :func:`garment_body` — a body model's base mesh in a pose as a :class:`BodyDescription`;
* :func:`torso_weights` — skinning weights for a garment that leaves the arms bare;
* :func:`pre_roll` and :func:`simulate` — from the build pose into a motion's first frame, then
  along the motion.

World frame: y up, the body facing +z, metres; poses in the body module's parameterisation.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import torch
from scipy.spatial import cKDTree

from monocloth_warp.body import BodyModel, slerp
from monocloth_warp.body.canonical import CanonicalPose, canonical_pose
from monocloth_warp.body.parts import region_from_weights

from .garments import BodyDescription, BodyLandmarks, Garment
from .solver import ClothSolver, ClothSolverConfig

_ARM_BONES = ("upperarm", "lowerarm", "wrist", "finger", "metacarpal")


def build_pose(body: BodyModel) -> torch.Tensor:
    """``[1, J, 3, 3]`` the pose garments are built in: the canonical star with the arms raised to horizontal.

    In the canonical star (arms 30° below horizontal) Anny's hands hang at waist height, where a
    dress's rings would wrap around them; raised, they are well above any skirt or dress.
    """
    pose = canonical_pose(body.data, CanonicalPose(leg_abduction_deg=15.0, arm_elevation_deg=0.0))
    return torch.as_tensor(pose, dtype=body.dtype, device=body.device)[None]


def garment_body(body: BodyModel, pose: torch.Tensor) -> BodyDescription:
    """A body model's base mesh in ``pose`` ``[1, J, 3, 3]`` as the garment builders' :class:`BodyDescription`."""
    tpl = body.template
    verts = body.forward(pose)[1][0].detach().cpu()
    joints = body.joints(pose)[0].detach().cpu().double().numpy()

    def at(semantic: str) -> tuple[float, float, float]:
        return tuple(float(c) for c in joints[body.data.bone(semantic)])

    sides = {f"{part}_{side}": at(f"{side}_{part}") for part in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle")
             for side in ("left", "right")}  # fmt: skip
    # The natural waist sits at the middle spine joint, a hand above the hip joints.
    landmarks = BodyLandmarks(neck=at("neck"), waist=at("spine2"), **sides)
    dense = torch.zeros(tpl.num_verts, body.num_joints, dtype=tpl.skin_weights.dtype)
    dense.scatter_add_(1, tpl.skin_indices.cpu(), tpl.skin_weights.cpu())
    return BodyDescription(verts, tpl.faces.cpu(), dense, landmarks)


def torso_weights(body: BodyModel, garment_verts: torch.Tensor, body_verts: torch.Tensor, k: int = 4) -> torch.Tensor:
    """``[V, J]`` skinning weights for a garment that leaves the arms bare: borrowed (inverse-distance,
    ``k`` nearest) from the body vertices that the arm bones do not mostly move, without their arm
    bones (``garment_verts [V, 3]`` and the base mesh's ``body_verts [Vb, 3]`` in the same pose).

    The garment builders borrow from the nearest body vertices of any limb; under the arms a bodice
    then takes arm weights and is dragged along (stretched into spikes) when the arms move.
    """
    tpl = body.template
    arm_bones = [n for n in body.joint_names if n.startswith(_ARM_BONES)]
    indices, weights = tpl.skin_indices.cpu(), tpl.skin_weights.cpu().double()
    keep = np.flatnonzero(~region_from_weights(indices.numpy(), weights.numpy(), body.joint_names, arm_bones))
    dist, idx = cKDTree(body_verts.detach().cpu().double().numpy()[keep]).query(
        garment_verts.detach().cpu().double().numpy(), k=k
    )
    w = 1.0 / np.maximum(dist, 1e-6)
    dense = torch.zeros(len(keep), body.num_joints, dtype=torch.float64)
    dense.scatter_add_(1, indices[keep], weights[keep])
    # The kept vertices move mostly with the torso; what the arm bones still give them (around the
    # armpits) goes too, or the bodice would follow the arms after all.
    dense[:, [body.joint_index(n) for n in arm_bones]] = 0.0
    out = torch.einsum("vk,vkj->vj", torch.as_tensor(w / w.sum(1, keepdims=True)), dense[torch.as_tensor(idx)])
    return (out / out.sum(1, keepdim=True)).to(torch.float32)


def pre_roll(
    start: torch.Tensor, first_pose: torch.Tensor, first_transl: torch.Tensor, seconds: float, fps: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Poses ``[P, J, 3, 3]`` and translations ``[P, 3]`` from ``start`` ``[1, J, 3, 3]`` into the first
    frame: hold for a fifth of ``seconds`` (the garment drops), ease over half, hold the rest (it
    settles). The first is ``start`` (at the origin), the last the first frame."""
    count = max(3, round(seconds * fps))
    hold, ramp = round(0.2 * count), max(2, round(0.5 * count))
    x = torch.linspace(0.0, 1.0, ramp, dtype=first_pose.dtype)
    ease = torch.cat([torch.zeros(hold), x * x * (3 - 2 * x), torch.ones(max(0, count - hold - ramp))]).to(x)
    poses = slerp(start.expand(len(ease), -1, -1, -1), first_pose.expand(len(ease), -1, -1, -1), ease[:, None])
    return poses, ease[:, None] * first_transl


def simulate(
    body: BodyModel,
    garment: Garment,
    start: torch.Tensor,
    poses: torch.Tensor,
    transl: torch.Tensor,
    solver: ClothSolverConfig,
    *,
    settle_seconds: float = 1.5,
    rest: torch.Tensor | None = None,
    device: torch.device | str = "cpu",
    log: Callable[[str], None] | None = None,
) -> torch.Tensor:
    """Garment positions ``[N, V, 3]`` (float32, on ``device``) along a motion, frame for frame.

    Args:
        body: the body model; its base mesh is what the cloth collides with.
        garment: the garment on the body in ``start`` (``garment.verts``: its positions there, the
            initial state); ``garment.skin_weights`` skin the pinned vertices.
        start: ``[1, J, 3, 3]`` the pose the garment is in (e.g. :func:`build_pose`).
        poses: ``[N, J, 3, 3]``, transl: ``[N, 3]``, the motion (body dtype and device).
        solver: the solver settings (``solver.fps`` must be the motion's frame rate).
        settle_seconds: length of the :func:`pre_roll` before the first frame.
        rest: ``[V, 3]`` the garment's rest shape (edge lengths, angles, masses) when it is not
            ``garment.verts`` (a garment whose rest shape is given in another pose).
        device: where the solver runs.
        log: called with a timing line.

    Pinned vertices follow the body by skinning relative to ``start``.
    """
    device = torch.device(device)
    roll_poses, roll_transl = pre_roll(start, poses[0], transl[0], settle_seconds, solver.fps)
    with torch.no_grad():
        bones, verts = body.forward(torch.cat([roll_poses, poses[1:]]), transl=torch.cat([roll_transl, transl[1:]]))
        bones = bones @ torch.linalg.inv(body.forward(start)[0])
        pins = garment.pin_targets(bones.to(device)).detach()
    verts = verts.detach().to(device)
    initial = garment.verts.to(device)
    cloth = ClothSolver(
        initial if rest is None else rest.to(device), garment.faces.to(device), verts[0],
        body.template.faces.to(device), garment.pinned.to(device), pins[0], solver, positions=initial,
    )  # fmt: skip
    first = roll_poses.shape[0] - 1  # the step that reaches the motion's first frame
    frames = []
    clock = time.perf_counter()
    for i in range(1, verts.shape[0]):
        x = cloth.step(verts[i], pins[i])
        if i >= first:
            frames.append(x)
    if log is not None:
        log(
            f"cloth: {garment.verts.shape[0]} vertices, {verts.shape[0] - 1} frames ({first} of pre-roll) × "
            f"{solver.substeps} substeps in {time.perf_counter() - clock:.1f} s"
        )
    return torch.stack(frames)


__all__ = ["build_pose", "garment_body", "pre_roll", "simulate", "torso_weights"]
