"""Procedural garments built around a canonical body: skirt, dress, shorts, trousers and T-shirt.

A garment is assembled from tubes of rings (structured quad strips, split into triangles): a skirt
or dress is one tube; trousers split the hip tube into two legs along a crotch seam; a T-shirt
splits the torso tube into two armholes and a neck opening along shoulder seams, then grows sleeves
and a yoke. Ring shapes come from the body: each ring is the support curve of the body's cross
section (its extent in every direction, so concavities are bridged as fabric does) plus an ease.
Loose garments hang from their widest section outward with a flare; fitted ones are then
shrink-wrapped to the ease distance with smoothing. Every garment ends with a push-out pass against
the body's signed distance, so no vertex starts closer to the skin than the clearance. The geometry
(rings, seams, sections, fitting) lives in ``_garment_geometry.py``.

The body is described by :class:`BodyDescription`, in the project frame (y up, facing +z, x toward
the body's left, metres), canonical pose with the arms clear of the torso (checked with an A-pose
with the arms 40° below horizontal). Garment vertices borrow skinning weights
from their nearest body vertices, which drive the attachment (pinned) vertices and can initialise a
posed garment.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from monocloth_warp.kernels import bending_stencils, skin_points

from . import _garment_geometry as geo

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class BodyLandmarks:
    """Joint positions of the canonical body (project frame, metres); ``*_left`` is at +x."""

    neck: Vec3
    shoulder_left: Vec3
    shoulder_right: Vec3
    elbow_left: Vec3
    elbow_right: Vec3
    wrist_left: Vec3
    wrist_right: Vec3
    waist: Vec3
    hip_left: Vec3
    hip_right: Vec3
    knee_left: Vec3
    knee_right: Vec3
    ankle_left: Vec3
    ankle_right: Vec3

    def __getitem__(self, name: str) -> np.ndarray:
        return np.asarray(getattr(self, name), dtype=np.float64)


@dataclass(frozen=True, eq=False)
class BodyDescription:
    """What the garment builders need to know about a body.

    Attributes:
        verts: ``[Vb, 3]`` canonical body vertices (project frame, metres).
        faces: ``[Fb, 3]`` outward-oriented triangles.
        skin_weights: ``[Vb, J]`` dense skinning weights (rows sum to 1).
        landmarks: joint positions.
    """

    verts: torch.Tensor
    faces: torch.Tensor
    skin_weights: torch.Tensor
    landmarks: BodyLandmarks


@dataclass(frozen=True, eq=False)
class Garment:
    """A garment template in its rest state on the canonical body.

    Attributes:
        name: e.g. ``"dress"``.
        verts: ``[V, 3]`` float32 rest positions (also the initial state), metres.
        faces: ``[F, 3]`` int64 triangles, consistently oriented outward, manifold.
        uvs: ``[Vt, 2]`` float32 texture coordinates in [0, 1]; one chart per tube.
        uv_faces: ``[F, 3]`` int64 indices into ``uvs`` (face-varying, as in OBJ files).
        skin_weights: ``[V, J]`` float32 weights borrowed from the nearest body vertices.
        pinned: ``[P]`` int64 vertices attached to the body (they follow their skinned positions).
        attachment: how the pinned vertices attach, in words.
    """

    name: str
    verts: torch.Tensor
    faces: torch.Tensor
    uvs: torch.Tensor
    uv_faces: torch.Tensor
    skin_weights: torch.Tensor
    pinned: torch.Tensor
    attachment: str = ""

    def skinned(self, bone_transforms: torch.Tensor, vertices: torch.Tensor | None = None) -> torch.Tensor:
        """Garment (or ``vertices`` subset) positions ``[T, V', 3]`` under LBS with the borrowed weights.

        Args:
            bone_transforms: ``[T, J, 4, 4]`` canonical → posed bone transforms of the body.
            vertices: optional ``[V']`` indices (e.g. :attr:`pinned`); default all vertices.
        """
        idx = slice(None) if vertices is None else vertices
        verts = self.verts.to(bone_transforms)[idx]
        weights = self.skin_weights.to(bone_transforms)[idx]
        return skin_points(verts, bone_transforms, weights)[0]

    def pin_targets(self, bone_transforms: torch.Tensor) -> torch.Tensor:
        """``[T, P, 3]`` positions of the pinned vertices at each frame (the solver's attachment input)."""
        return self.skinned(bone_transforms, self.pinned.to(bone_transforms.device))


def _finish(
    name: str,
    body: BodyDescription,
    builder: geo.Builder,
    pinned: np.ndarray,
    attachment: str,
    *,
    clearance: float,
    target: float | None,
    iterations: int,
    neighbours: int = 4,
) -> Garment:
    faces = np.concatenate(builder.faces).astype(np.int64)
    verts = builder.positions()
    # Orient outward: most faces should point away from the body centre line at their height.
    tri = verts[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centre = tri.mean(axis=1)
    axis_point = np.stack(
        [np.full(len(centre), body.landmarks.waist[0]), centre[:, 1], np.full(len(centre), body.landmarks.waist[2])],
        axis=1,
    )
    uv_faces = np.concatenate(builder.uv_faces).astype(np.int64)
    if np.mean(np.sum(normal * (centre - axis_point), axis=1) > 0) < 0.5:
        faces = faces[:, [0, 2, 1]]
        uv_faces = uv_faces[:, [0, 2, 1]]
    bending_stencils(torch.as_tensor(faces))  # raises unless manifold and consistently oriented
    verts = geo.fit(body, verts, faces, clearance=clearance, target=target, iterations=iterations)
    uvs = np.concatenate(builder.uvs)
    uvs[:, 0] /= max(uvs[:, 0].max(), 1e-9)
    weights = geo.borrow_weights(body, verts, neighbours)
    return Garment(
        name=name,
        verts=torch.tensor(verts, dtype=torch.float32),
        faces=torch.tensor(faces),
        uvs=torch.tensor(uvs, dtype=torch.float32),
        uv_faces=torch.tensor(uv_faces),
        skin_weights=weights,
        pinned=torch.tensor(np.unique(pinned), dtype=torch.int64),
        attachment=attachment,
    )


# ---------------------------------------------------------------------------------------------
# Garments.


def make_hanging(
    name: str,
    body: BodyDescription,
    top: float,
    hem: float,
    *,
    ease: float,
    fitted_above: float,
    flare: float,
    spacing: float,
    pin_above: float,
    attachment: str,
) -> Garment:
    """A garment that hangs as one tube from ``top`` down to ``hem`` (heights in metres): a skirt or dress.

    Each ring is the support curve of the body's torso and legs around the waist's vertical axis, plus
    ``ease``; above ``fitted_above`` the rings follow that shape, below it they hang: never inward
    going down, and widening by ``flare`` per metre below the hips. Rings at or above ``pin_above``
    are pinned (they follow the body by skinning); at least the top ring is.
    """
    b = geo.BodySections(body)
    lm = b.lm
    up = np.array([0.0, 1.0, 0.0])
    heights = np.linspace(top, hem, geo.count(top - hem, spacing))
    hem_radius = 0.3 + flare * max(0.0, b.hip_centre[1] - hem)
    segments = max(16, int(round(2 * np.pi * hem_radius / spacing / 4)) * 4)
    angles = 2 * np.pi * np.arange(segments) / segments
    centre = lambda y: np.array([lm.waist[0], y, lm.waist[2]])  # noqa: E731
    sections = geo.vertical_sections(b.torso_and_legs(), centre, heights, angles, slab=max(spacing, 0.015))
    radii = geo.hanging_radii(
        sections, heights, ease=ease, fitted_above=fitted_above, flare=flare, flare_below=b.hip_centre[1]
    )
    builder = geo.Builder()
    rings = [builder.add(geo.ring(centre(y), up, angles, r)) for y, r in zip(heights, radii, strict=True)]
    builder.tube(rings, chart=0)
    pinned = np.concatenate([rings[0]] + [r for r, y in zip(rings, heights, strict=True) if y >= pin_above - 1e-9])
    return _finish(name, body, builder, pinned, attachment, clearance=ease * 0.5, target=None, iterations=10)


def make_skirt(
    body: BodyDescription, *, length: float = 0.55, flare: float = 0.35, ease: float = 0.015, spacing: float = 0.02
) -> Garment:
    """A flared skirt from the waist; the waistband (top two rings) is pinned.

    Args:
        body: the canonical body.
        length: hem position as a fraction of the waist-to-ankle height (0.55 is about knee length).
        flare: how much the radius grows per metre of length below the hips.
        ease: clearance from the body at the waist and hips, metres.
        spacing: target edge length, metres.
    """
    lm = geo.BodySections(body).lm
    ankle = 0.5 * (lm["ankle_left"][1] + lm["ankle_right"][1])
    top = lm.waist[1]
    hem = top - length * (top - ankle)
    return make_hanging(
        "skirt",
        body,
        top,
        hem,
        ease=ease,
        fitted_above=top,
        flare=flare,
        spacing=spacing,
        pin_above=top - 1.5 * spacing,
        attachment="waistband (top two rings) skinned to the body",
    )


def make_dress(
    body: BodyDescription, *, length: float = 0.65, flare: float = 0.45, ease: float = 0.015, spacing: float = 0.02
) -> Garment:
    """A strapless dress with a fitted bodice and a loose flared skirt; the bodice is pinned.

    The bodice (from under the arms to the waist) follows the body by skinning; everything below the
    waist is free and shows the secondary motion.

    Args:
        body: the canonical body.
        length: hem position as a fraction of the waist-to-ankle height below the waist.
        flare: radius growth per metre below the waist.
        ease: clearance from the body along the bodice, metres.
        spacing: target edge length, metres (0.01 gives about 10k vertices on an adult body).
    """
    lm = geo.BodySections(body).lm
    ankle = 0.5 * (lm["ankle_left"][1] + lm["ankle_right"][1])
    waist = lm.waist[1]
    shoulder = 0.5 * (lm["shoulder_left"][1] + lm["shoulder_right"][1])
    top = shoulder - 0.35 * (shoulder - waist)
    hem = waist - length * (waist - ankle)
    return make_hanging(
        "dress",
        body,
        top,
        hem,
        ease=ease,
        fitted_above=waist,
        flare=flare,
        spacing=spacing,
        pin_above=waist,
        attachment="bodice (underarm to waist) skinned to the body",
    )


def make_trousers(
    body: BodyDescription, *, length: float = 0.95, ease: float = 0.02, spacing: float = 0.02, name: str = "trousers"
) -> Garment:
    """Trousers from the waist, split into two legs at a crotch seam; the waistband is pinned.

    Args:
        body: the canonical body.
        length: hem position as a fraction of the crotch-to-ankle height (0.3 gives shorts).
        ease: clearance from the body, metres.
        spacing: target edge length, metres.
    """
    b = geo.BodySections(body)
    lm = b.lm
    up = np.array([0.0, 1.0, 0.0])
    top = lm.waist[1]
    crotch = b.hip_centre[1] - 0.35 * np.linalg.norm(lm["hip_left"] - lm["hip_right"])
    segments = max(16, int(round(2 * np.pi * 0.2 / spacing / 4)) * 4)
    angles = 2 * np.pi * np.arange(segments) / segments  # 0: front centre, N/4: left side, N/2: back
    heights = np.linspace(top, crotch, geo.count(top - crotch, spacing))
    centre = lambda y: np.array([lm.waist[0], y, lm.waist[2]])  # noqa: E731
    sections = geo.vertical_sections(b.torso_and_legs(), centre, heights, angles, slab=max(spacing, 0.015))
    radii = geo.hanging_radii(sections, heights, ease=ease, fitted_above=top, flare=0.0, flare_below=crotch)
    builder = geo.Builder()
    hip_rings = [builder.add(geo.ring(centre(y), up, angles, r)) for y, r in zip(heights, radii, strict=True)]
    builder.tube(hip_rings, chart=0)
    last = hip_rings[-1]
    pos = builder.positions()
    front, back = pos[last[0]], pos[last[segments // 2]]
    gap = 0.5 * np.linalg.norm(lm["hip_left"] - lm["hip_right"])
    t = np.linspace(0, 1, max(3, int(np.ceil(np.linalg.norm(front - back) / spacing))) + 1)[1:-1]
    seam_pts = front + t[:, None] * (back - front) - np.sin(np.pi * t)[:, None] * up * 0.4 * gap
    seam = builder.add(seam_pts)
    left_loop, right_loop = geo.split(last, 0, segments // 2, seam)
    ankle_y = 0.5 * (lm["ankle_left"][1] + lm["ankle_right"][1])
    hem = crotch - length * (crotch - ankle_y)
    for chart, (side, loop) in enumerate((("left", left_loop), ("right", right_loop)), start=1):
        hip, knee, ankle = lm[f"hip_{side}"], lm[f"knee_{side}"], lm[f"ankle_{side}"]

        def axis_point(y: float, hip=hip, knee=knee, ankle=ankle) -> np.ndarray:
            if y >= knee[1]:
                s = (hip[1] - y) / (hip[1] - knee[1])
                return hip + np.clip(s, 0, 1) * (knee - hip)
            s = (knee[1] - y) / (knee[1] - ankle[1])
            return knee + np.clip(s, 0, 1) * (ankle - knee)

        leg_heights = np.linspace(crotch, hem, geo.count(crotch - hem, spacing))
        centres = np.stack([axis_point(y) for y in leg_heights])
        geo.grow_tube(builder, loop, centres, up, b.leg_points(side), ease=ease, slab=max(spacing, 0.015), chart=chart)
    pinned = np.concatenate(hip_rings[:2])
    return _finish(
        name,
        body,
        builder,
        pinned,
        "waistband (top two rings) skinned to the body",
        clearance=ease * 0.5,
        target=ease,
        iterations=20,
    )


def make_shorts(body: BodyDescription, *, length: float = 0.3, ease: float = 0.02, spacing: float = 0.02) -> Garment:
    """Shorts: :func:`make_trousers` cut at ``length`` of the crotch-to-ankle height."""
    return make_trousers(body, length=length, ease=ease, spacing=spacing, name="shorts")


def make_tshirt(body: BodyDescription, *, ease: float = 0.02, sleeve: float = 0.45, spacing: float = 0.02) -> Garment:
    """A T-shirt: torso tube from the hips, shoulder seams, short sleeves and a yoke up to the neckline.

    The neckline and the shoulder seams are pinned (the shirt hangs from the shoulders).

    Args:
        body: the canonical body.
        ease: clearance from the body, metres.
        sleeve: sleeve length as a fraction of the shoulder-to-elbow length.
        spacing: target edge length, metres.
    """
    b = geo.BodySections(body)
    lm = b.lm
    up = np.array([0.0, 1.0, 0.0])
    shoulder_y = 0.5 * (lm["shoulder_left"][1] + lm["shoulder_right"][1])
    width = np.linalg.norm(lm["shoulder_left"] - lm["shoulder_right"])
    armpit = shoulder_y - 0.3 * width
    hem = b.hip_centre[1]
    segments = max(24, int(round(2 * np.pi * 0.2 / spacing / 8)) * 8)
    angles = 2 * np.pi * np.arange(segments) / segments  # 0 front, N/4 left side, N/2 back, 3N/4 right
    heights = np.linspace(hem, armpit, geo.count(armpit - hem, spacing))
    centre = lambda y: np.array([lm.waist[0], y, lm.waist[2]])  # noqa: E731
    torso_pts = b.verts[~b.arm]
    sections = geo.vertical_sections(torso_pts, centre, heights, angles, slab=max(spacing, 0.015))
    radii = [geo.smooth_circular(r + ease) for r in geo.fill(sections)]
    builder = geo.Builder()
    torso = [builder.add(geo.ring(centre(y), up, angles, r)) for y, r in zip(heights, radii, strict=True)]
    builder.tube(torso, chart=0)
    ring = torso[-1]
    quarter, eighth = segments // 4, segments // 8
    loops = {}
    rest = ring
    for side, at in (("left", quarter), ("right", 3 * quarter)):
        s = lm[f"shoulder_{side}"]
        pos = builder.positions()
        i_a, i_b = int(np.nonzero(rest == ring[at - eighth])[0][0]), int(np.nonzero(rest == ring[at + eighth])[0][0])
        p_a, p_b = pos[rest[i_a]], pos[rest[i_b]]
        top = b.verts[np.linalg.norm((b.verts - s)[:, [0, 2]], axis=1) < 0.06][:, 1].max() + ease
        n = max(3, int(np.ceil(2.2 * np.linalg.norm(p_a - p_b) / spacing)))
        t = np.linspace(0, 1, n + 1)[1:-1]
        bump = np.sin(np.pi * t)[:, None]
        line = p_a + t[:, None] * (p_b - p_a)
        seam_pts = line + bump * (np.array([s[0], top, line[:, 2].mean()]) - line) * np.array([0.6, 1.0, 0.0])
        seam = builder.add(seam_pts)
        loops[side], rest = geo.split(rest, i_a, i_b, seam)
        loops[f"{side}_seam"] = seam
    for chart, side in enumerate(("left", "right"), start=1):
        s, e = lm[f"shoulder_{side}"], lm[f"elbow_{side}"]
        axis = (e - s) / np.linalg.norm(e - s)
        loop = loops[side]
        depth = float(((builder.positions()[loop] - s) @ axis).mean())
        length = sleeve * np.linalg.norm(e - s)
        offsets = np.linspace(max(depth, 0.02), length, geo.count(length, spacing, 3))
        centres = s + offsets[:, None] * axis
        geo.grow_tube(
            builder, loop, centres, axis, b.arm_points(side), ease=ease, slab=max(spacing, 0.015), chart=chart
        )
    neck = lm["neck"]
    neck_pts = builder.positions()[rest]
    base, _ = geo.loop_angles(neck_pts, neck, up)
    neck_r = geo.support_radii(b.verts, neck + up * 0.02, up, base, 0.02)
    neck_r = np.full(len(rest), 0.07) if neck_r is None else geo.smooth_circular(neck_r + ease, 4)
    neck_ring = geo.ring(neck + up * 0.02, up, base, neck_r)
    count = geo.count(float(np.linalg.norm(neck_pts - neck_ring, axis=1).mean()), spacing, 3)
    rings = [rest] + [builder.add(neck_pts + (neck_ring - neck_pts) * t) for t in np.linspace(0, 1, count)[1:]]
    builder.tube(rings, chart=3)
    pinned = np.concatenate([rings[-1], loops["left_seam"], loops["right_seam"]])
    return _finish(
        "tshirt",
        body,
        builder,
        pinned,
        "neckline and shoulder seams skinned to the body",
        clearance=ease * 0.5,
        target=ease,
        iterations=30,
    )


GARMENTS: dict[str, Callable[..., Garment]] = {
    "skirt": make_skirt,
    "dress": make_dress,
    "shorts": make_shorts,
    "trousers": make_trousers,
    "tshirt": make_tshirt,
}


def make_garment(name: str, body: BodyDescription, **options) -> Garment:
    """Build a garment by name (``skirt``, ``dress``, ``shorts``, ``trousers``, ``tshirt``)."""
    if name not in GARMENTS:
        raise ValueError(f"name: expected one of {sorted(GARMENTS)}, got {name!r}")
    return GARMENTS[name](body, **options)


__all__ = [
    "GARMENTS",
    "BodyDescription",
    "BodyLandmarks",
    "Garment",
    "make_dress",
    "make_garment",
    "make_hanging",
    "make_shorts",
    "make_skirt",
    "make_trousers",
    "make_tshirt",
]
