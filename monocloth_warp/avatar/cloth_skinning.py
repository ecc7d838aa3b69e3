"""Skinning of loose garments: a skirt or dress hangs from the hips, it is not split by the legs.

The avatar's Gaussians are skinned with the body's own weights, so a cloth Gaussian on the thigh
follows the thigh. A skirt's material does not: it hangs from the waist and the legs move inside it,
so with body skinning the same Gaussian sweeps across the skirt's print from frame to frame (its
colour averages to a blur) and the legs tear the skirt apart between them. :func:`hip_skinning`
hands the leg bones' share of the cloth Gaussians' weights to the pelvis (the skinning root), so
the garment moves rigidly with the hips below the waist; CloSim's offsets and the collision term
then move it off the legs and let it swing. For trousers the body's skinning is the right one.

:func:`resolve_cloth_skinning` picks between them (``ModelConfig.cloth_skinning``): ``"body"``,
``"hips"`` or ``"auto"``, which asks the video itself (:func:`leg_gap_evidence`): in the frames where
the legs stand apart, is the space between the thighs cloth (a skirt or a dress spans it) or
background (trousers, shorts, bare legs)? Nothing a synthetic subject records about its garment is
read: a fit sees what a real video gives it (its masks, cloth labels, cameras and body poses).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

CLOTH_SKINNING = ("auto", "body", "hips")
# Where between the thighs the evidence is sampled: fractions along each thigh (hip → knee) and,
# between the two thighs' points, fractions across (the middle of the gap, away from either leg).
_ALONG = (0.5, 0.625, 0.75, 0.875, 1.0)
_ACROSS = (0.3, 0.4, 0.5, 0.6, 0.7)


def leg_bones(body) -> tuple[torch.Tensor, int]:
    """``([J] bool, root)``: the bones from each hip's drive bone down (thighs, shins, feet, toes) of a
    :class:`~monocloth_warp.body.BodyModel`, and the index of its pelvis bone."""
    parents = list(body.parents)
    hips = {body.data.bone("left_hip"), body.data.bone("right_hip")}
    legs = torch.zeros(len(parents), dtype=torch.bool)
    for bone in range(len(parents)):
        b = bone
        while b >= 0 and b not in hips:
            b = parents[b]
        legs[bone] = b >= 0
    return legs, body.data.bone("pelvis")


def hip_skinning(skin_indices: torch.Tensor, cloth: torch.Tensor, legs: torch.Tensor, root: int) -> torch.Tensor:
    """Skinning indices ``[N, K]`` with every leg bone (``legs [J]`` bool) of the rows in ``cloth [N]``
    (bool) replaced by ``root``: those weights now move with the pelvis. Weights are unchanged (a
    row may name the root more than once; skinning sums its slots)."""
    if skin_indices.dim() != 2 or cloth.shape != skin_indices.shape[:1]:
        raise ValueError(f"skin_indices [N, K] and cloth [N]: got {list(skin_indices.shape)} and {list(cloth.shape)}")
    if not 0 <= root < legs.numel() or bool(legs[root]):
        raise ValueError(f"root: expected a bone in [0, {legs.numel()}) that is not a leg bone, got {root}")
    legs = legs.to(skin_indices.device)
    replace = cloth.to(skin_indices.device, torch.bool)[:, None] & legs[skin_indices]
    return torch.where(replace, torch.full_like(skin_indices, root), skin_indices)


@dataclass(frozen=True)
class LegGapEvidence:
    """What the video shows between the legs (:func:`leg_gap_evidence`).

    Attributes:
        points: sample points that lay in a visible gap between the thighs (farther than the margin
            from every projected body vertex, inside the image).
        covered: how many of them the cloth mask covers.
        frames: frames with at least one such point.
        min_points: fewer points than this decide nothing (the legs never stood apart).
        min_share: the covered share at or above which the garment is loose.
    """

    points: int
    covered: int
    frames: int
    min_points: int = 12
    min_share: float = 0.5

    @property
    def share(self) -> float:
        return self.covered / self.points if self.points else 0.0

    @property
    def loose(self) -> bool:
        """A skirt or dress: enough gap points seen, and cloth over at least ``min_share`` of them."""
        return self.points >= self.min_points and self.share >= self.min_share

    def describe(self) -> str:
        if self.points < self.min_points:
            return (f"the legs stand apart in too few frames to tell ({self.points} points between the thighs, "
                    f"{self.min_points} needed): the garment is taken to follow the legs")  # fmt: skip
        verdict = "a skirt or dress" if self.loose else "the garment follows the legs"
        share = f"{100 * self.share:.0f}%"
        return f"cloth covers {share} of {self.points} points between the thighs in {self.frames} frames: {verdict}"


def leg_gap_evidence(
    verts: torch.Tensor,
    legs: torch.Tensor,
    Ks: torch.Tensor,
    cloth_masks: torch.Tensor,
    *,
    margin: float = 0.04,
) -> LegGapEvidence:
    """Whether the cloth masks span the gap between the thighs, in the frames where there is one.

    For each frame, points between the two thighs (at :data:`_ALONG` fractions from hip to knee,
    :data:`_ACROSS` fractions across) are projected; a point counts where it is farther than
    ``margin`` metres (projected at its depth) from every projected body vertex, so the body itself
    cannot cover it there (the legs stand apart and nothing else is in front). A skirt or dress covers
    such points with cloth; trousers, shorts and bare legs leave them to the background.

    Args:
        verts: ``[F, V, 3]`` posed body vertices in each frame's camera frame (OpenCV: +z forward).
        legs: ``[F, 4, 3]`` the left hip, right hip, left knee and right knee joints, same frame.
        Ks: ``[F, 3, 3]`` intrinsics (pixels).
        cloth_masks: ``[F, H, W]`` bool (or 0/1), the frames' cloth labels.
        margin: metres a point must keep from the projected body.
    """
    if verts.dim() != 3 or verts.shape[-1] != 3:
        raise ValueError(f"verts: expected [F, V, 3], got {list(verts.shape)}")
    frames = verts.shape[0]
    for name, t, shape in (("legs", legs, (frames, 4, 3)), ("Ks", Ks, (frames, 3, 3))):
        if tuple(t.shape) != shape:
            raise ValueError(f"{name}: expected {list(shape)}, got {list(t.shape)}")
    if cloth_masks.dim() != 3 or cloth_masks.shape[0] != frames:
        raise ValueError(f"cloth_masks: expected [{frames}, H, W], got {list(cloth_masks.shape)}")
    if not margin > 0:
        raise ValueError(f"margin: expected metres > 0, got {margin!r}")
    height, width = cloth_masks.shape[1:]
    dtype = verts.dtype
    along = torch.tensor(_ALONG, dtype=dtype, device=verts.device)[:, None, None]
    across = torch.tensor(_ACROSS, dtype=dtype, device=verts.device)[None, :, None]

    def project(x: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
        z = x[..., 2:].clamp_min(1e-6)
        return (x[..., :2] / z) * K.diagonal()[:2] + K[:2, 2]

    points = covered = seen = 0
    for f in range(frames):
        hip_l, hip_r, knee_l, knee_r = legs[f]
        left = hip_l + along * (knee_l - hip_l)  # [A, 1, 3]
        right = hip_r + along * (knee_r - hip_r)
        samples = (left + across * (right - left)).reshape(-1, 3)  # [A * C, 3]
        front = (samples[:, 2] > 1e-3) & (verts[f, :, 2].min() > 1e-3)
        uv = project(samples, Ks[f])
        body_uv = project(verts[f], Ks[f])
        clear = torch.cdist(uv, body_uv).min(dim=1).values  # pixels to the nearest body vertex
        need = margin * Ks[f, 0, 0] / samples[:, 2].clamp_min(1e-6)
        px = uv.round().long()
        inside = (px[:, 0] >= 0) & (px[:, 0] < width) & (px[:, 1] >= 0) & (px[:, 1] < height)
        gap = front & inside & (clear > need)
        if not bool(gap.any()):
            continue
        px = px[gap]
        hits = cloth_masks[f][px[:, 1], px[:, 0]].bool()
        points += int(gap.sum())
        covered += int(hits.sum())
        seen += 1
    return LegGapEvidence(points=points, covered=covered, frames=seen)


def resolve_cloth_skinning(choice: str, evidence: LegGapEvidence | None = None) -> str:
    """``"body"`` or ``"hips"`` for a ``ModelConfig.cloth_skinning`` choice; ``"auto"`` needs the video's
    :class:`LegGapEvidence`."""
    if choice not in CLOTH_SKINNING:
        raise ValueError(f"model.cloth_skinning: expected one of {CLOTH_SKINNING}, got {choice!r}")
    if choice != "auto":
        return choice
    if evidence is None:
        raise ValueError("model.cloth_skinning 'auto': needs the video's leg-gap evidence (leg_gap_evidence)")
    return "hips" if evidence.loose else "body"


def resolve_upsampled(choice: bool | str, evidence: LegGapEvidence | None = None) -> bool:
    """Whether a fit uses the upsampled template for a ``ModelConfig.upsampled`` choice (``True``,
    ``False`` or ``"auto"``). ``"auto"`` needs the video's :class:`LegGapEvidence`: the upsampled template
    where the clothing follows the body (trousers, shorts, bare legs: a print that rides the body,
    which more Gaussians resolve), the base mesh under a skirt or dress (a print that slides over the
    body, where more Gaussians were no gain across the subjects measured; docs/fidelity.md)."""
    if isinstance(choice, bool):
        return choice
    if choice != "auto":
        raise ValueError(f"model.upsampled: expected true, false or 'auto', got {choice!r}")
    if evidence is None:
        raise ValueError("model.upsampled 'auto': needs the video's leg-gap evidence (leg_gap_evidence)")
    return not evidence.loose


__all__ = [
    "CLOTH_SKINNING",
    "LegGapEvidence",
    "hip_skinning",
    "leg_bones",
    "leg_gap_evidence",
    "resolve_cloth_skinning",
    "resolve_upsampled",
]
