"""A procedural stand-in body: a smooth union of capsules in an A-pose with 9 bones, and two motions.

Used by the cloth tests, the cloth benchmark and the garment example until the real body model is
wired in. Project frame: y up, facing +z, x toward the body's left, metres; about 1.72 m tall.

Bones: 0 root (torso, neck, head), 1/2 left thigh/shin, 3/4 right thigh/shin, 5/6 left upper arm/
forearm (with the hand), 7/8 right upper arm/forearm. The surface is one closed, outward-oriented
marching-cubes mesh (no internal surfaces, as a real body model has none).
"""

from __future__ import annotations

import math

import numpy as np
import skimage.measure
import torch
import trimesh

from monocloth_warp.cloth.garments import BodyDescription, BodyLandmarks
from monocloth_warp.kernels import skin_points

NUM_BONES = 9
PARENTS = (-1, 0, 1, 0, 3, 0, 5, 0, 7)

_ARM_DIR = np.array([math.sin(math.radians(40)), -math.cos(math.radians(40)), 0.0])
JOINTS = {
    "root": np.array([0.0, 0.95, 0.0]),
    "hip_left": np.array([0.09, 0.90, 0.0]),
    "knee_left": np.array([0.09, 0.50, 0.01]),
    "ankle_left": np.array([0.09, 0.09, 0.0]),
    "shoulder_left": np.array([0.19, 1.40, 0.0]),
}
JOINTS["elbow_left"] = JOINTS["shoulder_left"] + 0.28 * _ARM_DIR
JOINTS["wrist_left"] = JOINTS["elbow_left"] + 0.25 * _ARM_DIR
for _name in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist"):
    JOINTS[f"{_name}_right"] = JOINTS[f"{_name}_left"] * np.array([-1.0, 1.0, 1.0])
# Pivot of each bone (bone 0 pivots at the root).
PIVOTS = np.stack(
    [
        JOINTS[k]
        for k in (
            "root",
            "hip_left",
            "knee_left",
            "hip_right",
            "knee_right",
            "shoulder_left",
            "elbow_left",
            "shoulder_right",
            "elbow_right",
        )
    ]
)


def _capsule_sdf(points: np.ndarray, a: np.ndarray, b: np.ndarray, radius: float, flatten: float = 1.0) -> np.ndarray:
    """Signed distance to a capsule (approximate when flattened front to back by ``flatten``)."""
    p, a, b = points * [1.0, 1.0, 1.0 / flatten], a * [1.0, 1.0, 1.0 / flatten], b * [1.0, 1.0, 1.0 / flatten]
    ab = b - a
    t = np.clip((p - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1) - radius


def _parts() -> list[tuple[np.ndarray, np.ndarray, float, float, int]]:
    """(start, end, radius, front-back flattening, bone) of each capsule."""
    j = JOINTS
    parts = [
        (np.array([0.0, 0.98, 0.0]), np.array([0.0, 1.28, 0.0]), 0.15, 0.68, 0),  # torso
        (np.array([0.0, 1.05, 0.0]), np.array([0.0, 1.05, 0.0]), 0.13, 0.75, 0),  # waist
        (np.array([0.0, 1.30, 0.0]), np.array([0.0, 1.52, 0.0]), 0.05, 1.0, 0),  # neck
        (np.array([0.0, 1.60, 0.01]), np.array([0.0, 1.64, 0.01]), 0.095, 1.0, 0),  # head
        (np.array([0.0, 0.93, -0.01]), np.array([0.0, 0.93, -0.01]), 0.14, 0.75, 0),  # pelvis
    ]
    for side, (thigh, shin, upper, fore) in (("left", (1, 2, 5, 6)), ("right", (3, 4, 7, 8))):
        hip, knee, ankle = j[f"hip_{side}"], j[f"knee_{side}"], j[f"ankle_{side}"]
        shoulder, elbow, wrist = j[f"shoulder_{side}"], j[f"elbow_{side}"], j[f"wrist_{side}"]
        hand = wrist + 0.09 * (wrist - elbow) / np.linalg.norm(wrist - elbow)
        parts += [
            (hip, knee, 0.075, 1.0, thigh),
            (knee, ankle, 0.05, 1.0, shin),
            (ankle, ankle + np.array([0.0, -0.05, 0.15]), 0.035, 1.0, shin),
            (shoulder, elbow, 0.045, 1.0, upper),
            (elbow, wrist, 0.037, 1.0, fore),
            (wrist, hand, 0.03, 1.0, fore),
        ]
    return parts


def proxy_body(cell: float = 0.025, dtype: torch.dtype = torch.float32) -> BodyDescription:
    """The proxy body in its canonical A-pose: one closed surface (a smooth union of capsules).

    Args:
        cell: marching-cubes cell size in metres (0.025 gives about 3k vertices, 0.012 about 13k).
        dtype: dtype of the vertices and skinning weights.

    Skinning weights blend the bones of nearby capsules (a soft minimum of their distances), so the
    surface bends smoothly at the joints.
    """
    parts = _parts()
    lo, hi = np.array([-0.72, -0.04, -0.2]), np.array([0.72, 1.78, 0.3])
    axes = [np.arange(lo[i], hi[i] + cell, cell) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    dists = np.stack([_capsule_sdf(grid, a, b, r, f) for a, b, r, f, _ in parts], axis=1)
    k = 0.03  # smooth-union blend radius
    nearest = dists.min(axis=1)
    field = nearest - k * np.log(np.exp(-(dists - nearest[:, None]) / k).sum(axis=1))
    verts, faces, _, _ = skimage.measure.marching_cubes(
        field.reshape([len(a) for a in axes]), level=0.0, spacing=(cell, cell, cell)
    )
    verts = verts + lo
    mesh = trimesh.Trimesh(verts, faces, process=True)
    if mesh.volume < 0:
        mesh.invert()
    verts, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    part_d = np.stack([_capsule_sdf(verts, a, b, r, f) for a, b, r, f, _ in parts], axis=1)
    soft = np.exp(-(part_d - part_d.min(axis=1, keepdims=True)) / 0.015)
    weights = np.zeros((len(verts), NUM_BONES))
    for column, (_, _, _, _, bone) in enumerate(parts):
        weights[:, bone] += soft[:, column]
    weights /= weights.sum(axis=1, keepdims=True)
    landmarks = BodyLandmarks(
        neck=(0.0, 1.47, 0.0),
        waist=(0.0, 1.05, 0.0),
        **{
            name: tuple(float(c) for c in JOINTS[name])
            for name in (
                "shoulder_left",
                "shoulder_right",
                "elbow_left",
                "elbow_right",
                "wrist_left",
                "wrist_right",
                "hip_left",
                "hip_right",
                "knee_left",
                "knee_right",
                "ankle_left",
                "ankle_right",
            )
        },
    )
    return BodyDescription(
        verts=torch.tensor(verts, dtype=dtype),
        faces=torch.tensor(faces, dtype=torch.int64),
        skin_weights=torch.tensor(weights, dtype=dtype),
        landmarks=landmarks,
    )


def _rot_x(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    r = np.zeros((*angle.shape, 3, 3))
    r[..., 0, 0] = 1
    r[..., 1, 1], r[..., 1, 2], r[..., 2, 1], r[..., 2, 2] = c, -s, s, c
    return r


def _rot_y(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    r = np.zeros((*angle.shape, 3, 3))
    r[..., 1, 1] = 1
    r[..., 0, 0], r[..., 0, 2], r[..., 2, 0], r[..., 2, 2] = c, s, -s, c
    return r


def bone_transforms(local_rotations: np.ndarray, root_translation: np.ndarray) -> torch.Tensor:
    """Forward kinematics: local rotations ``[T, 9, 3, 3]`` about each pivot and root motion ``[T, 3]``.

    Returns ``[T, 9, 4, 4]`` canonical → posed bone transforms.
    """
    frames = local_rotations.shape[0]
    out = np.zeros((frames, NUM_BONES, 4, 4))
    for b in range(NUM_BONES):
        local = np.tile(np.eye(4), (frames, 1, 1))
        local[:, :3, :3] = local_rotations[:, b]
        local[:, :3, 3] = PIVOTS[b] - local_rotations[:, b] @ PIVOTS[b]
        if PARENTS[b] < 0:
            local[:, :3, 3] += root_translation
            out[:, b] = local
        else:
            out[:, b] = out[:, PARENTS[b]] @ local
    return torch.tensor(out, dtype=torch.float32)


def walk(frames: int, fps: float = 30.0, speed: float = 1.1, cadence: float = 0.9) -> torch.Tensor:
    """A walk forward (+z): ``[T, 9, 4, 4]`` bone transforms, starting from the rest pose at frame 0."""
    t = np.arange(frames) / fps
    ramp = np.clip(t / 0.5, 0.0, 1.0)  # ease in from the rest pose over half a second
    phase = 2 * np.pi * cadence * t
    rot = np.tile(np.eye(3), (frames, NUM_BONES, 1, 1))
    swing = np.radians(28) * np.sin(phase) * ramp
    rot[:, 1] = _rot_x(-swing)
    rot[:, 3] = _rot_x(swing)
    rot[:, 2] = _rot_x(np.radians(45) * np.clip(np.sin(phase - 1.2), 0, None) * ramp)
    rot[:, 4] = _rot_x(np.radians(45) * np.clip(np.sin(phase + np.pi - 1.2), 0, None) * ramp)
    rot[:, 5] = _rot_x(swing * 0.8)
    rot[:, 7] = _rot_x(-swing * 0.8)
    rot[:, 6] = _rot_x(-np.radians(15) * ramp * np.ones_like(t))
    rot[:, 8] = rot[:, 6]
    rot[:, 0] = _rot_y(np.radians(5) * np.sin(phase) * ramp)
    distance = np.cumsum(np.concatenate([[0.0], speed * ramp[1:] / fps]))
    translation = np.stack([np.zeros_like(t), 0.015 * np.cos(2 * phase) * ramp, distance], axis=1)
    return bone_transforms(rot, translation)


def fast_motion(frames: int, fps: float = 30.0) -> torch.Tensor:
    """A deliberately violent motion (jumping, spinning, kicking) for robustness tests: ``[T, 9, 4, 4]``."""
    t = np.arange(frames) / fps
    ramp = np.clip(t / 0.2, 0.0, 1.0)
    rot = np.tile(np.eye(3), (frames, NUM_BONES, 1, 1))
    rot[:, 0] = _rot_y(np.radians(120) * np.sin(2 * np.pi * 1.3 * t) * ramp)
    kick = np.radians(70) * np.sin(2 * np.pi * 2.1 * t) * ramp
    rot[:, 1] = _rot_x(-kick)
    rot[:, 3] = _rot_x(kick)
    rot[:, 2] = _rot_x(np.radians(80) * np.abs(np.sin(2 * np.pi * 2.1 * t)) * ramp)
    rot[:, 4] = rot[:, 2]
    rot[:, 5] = _rot_x(np.radians(90) * np.sin(2 * np.pi * 2.5 * t) * ramp)
    rot[:, 7] = _rot_x(-np.radians(90) * np.sin(2 * np.pi * 2.5 * t) * ramp)
    translation = np.stack(
        [0.2 * np.sin(2 * np.pi * 0.7 * t) * ramp, 0.25 * np.abs(np.sin(2 * np.pi * 1.6 * t)) * ramp, np.zeros_like(t)],
        axis=1,
    )
    return bone_transforms(rot, translation)


def pose(body: BodyDescription, transforms: torch.Tensor) -> torch.Tensor:
    """``[T, Vb, 3]`` posed body vertices for ``[T, 9, 4, 4]`` bone transforms."""
    t = transforms.to(body.verts)
    return skin_points(body.verts, t, body.skin_weights)[0]
