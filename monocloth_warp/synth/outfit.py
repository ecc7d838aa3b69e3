"""Clothes painted onto a body: a t-shirt and trousers as regions of the body's texture, labelled per texel.

Tight clothes move with the skin, so a synthetic subject can wear them without a garment mesh or a
simulation: :func:`paint_outfit` paints them into the body texture and returns, beside the texture, a
label texture (the label-map class every texel shows, for the ray caster's label channel) and a
label per body vertex (for the ground-truth garment meshes: the body's faces under the clothes).

Everything is decided on the canonical template (the star pose; y up, the body facing +z, metres),
by the same function for texels and vertices:

* **Limbs.** Every point belongs to the torso (with neck and head), an arm or a leg — the group of
  bones that holds most of its skinning weight — and gets cylindrical coordinates around that limb's
  axis (pelvis → neck, shoulder → elbow → wrist, hip → knee → ankle): the distance along it, the
  angle from the front and the distance from it.
* **Regions.** The t-shirt covers the torso from the waistband up to a crew neckline and the arms to
  the middle of the upper arm; the trousers everything below the waistband down to a hem above the
  ankles; the feet and ankles below the hem wear shoes.
* **Detail, placed by those coordinates** (sizes in metres, so they are the same on every body): the
  fabric's print on the shirt's front, back and sleeves, each a panel in its own coordinates; seams
  where the panels meet (the side, shoulder and underarm seams, the trousers' side seams and inseams)
  and where a sleeve meets the body; rib bands at the neckline and the sleeves' ends; denim with
  fading, a waistband with belt loops and a button, fly and pocket topstitching, hems; shoes with a sole.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np

from monocloth_warp.body import BodyModel
from monocloth_warp.kernels.uvbake import uv_positions

from . import textures
from .anny_appearance import AnnyAppearance
from .textures import dilate

OUTFIT_LABELS = ("body", "upper_garment", "lower_garment", "shoes")  # what paint_outfit labels texels with
_LIMBS = ("torso", "arm.L", "arm.R", "leg.L", "leg.R")
_ARM_BONES = ("upperarm", "lowerarm", "wrist", "finger", "metacarpal")
_LEG_BONES = ("upperleg", "lowerleg", "foot", "toe")
_FOOT_BONES = ("foot", "toe")

# Sizes, metres (or fractions of a limb).
_WAIST_ABOVE_HIPS = 0.15  # waistband's top above the hip joints, as a share of the hips-to-neck length
_WAISTBAND = 0.04
_SLEEVE = 0.45  # sleeve length as a share of the upper arm
_RIB = 0.016  # neck and sleeve bands
_HEM_ABOVE_ANKLE = 0.035
_TROUSER_HEM = 0.03
_SEAM = 0.0022  # half-width of a seam line
_STITCH = 0.0012  # half-width of a topstitch line
_STITCH_OFFSET = 0.005  # its distance from the seam

_SHIRT_RIB = (0.1, 0.14, 0.3)
_DENIM = (0.16, 0.24, 0.42)
_THREAD = (0.86, 0.62, 0.26)
_SHOE, _SOLE = (0.13, 0.13, 0.14), (0.92, 0.91, 0.88)
_BUTTON = (0.72, 0.69, 0.62)


@dataclass(frozen=True)
class Outfit:
    """A body texture with clothes painted on, and what each texel and vertex shows.

    Attributes:
        texture: [H, W, 3] float32 sRGB, the skin texture with the clothes painted over it.
        labels: [H, W] uint8 label-map values (one of :data:`OUTFIT_LABELS` per texel), dilated past
            the UV islands like the texture.
        vertex_labels: [V] uint8 label-map values of the template's vertices, by the same rules.
    """

    texture: np.ndarray
    labels: np.ndarray
    vertex_labels: np.ndarray

    def faces_under(self, faces: np.ndarray, label: int) -> np.ndarray:
        """Indices of the ``faces`` [F, 3] with at least two corners labelled ``label``."""
        return np.flatnonzero((self.vertex_labels[faces] == label).sum(1) >= 2)


@dataclass(frozen=True)
class _Skeleton:
    """The canonical joints the regions are laid out by; limb axes as polylines [K, 3]."""

    axes: dict[str, np.ndarray]
    waist: float  # height of the waistband's top
    neck: np.ndarray  # the neck joint

    @staticmethod
    def of(body: BodyModel) -> _Skeleton:
        joints = body.canonical_joints.detach().cpu().double().numpy()

        def at(*names: str) -> np.ndarray:
            return np.stack([joints[body.data.bone(n)] for n in names])

        axes = {"torso": at("pelvis", "neck")}
        for side, key in (("left", "L"), ("right", "R")):
            axes[f"arm.{key}"] = at(f"{side}_shoulder", f"{side}_elbow", f"{side}_wrist")
            axes[f"leg.{key}"] = at(f"{side}_hip", f"{side}_knee", f"{side}_ankle")
        hips = 0.5 * (axes["leg.L"][0, 1] + axes["leg.R"][0, 1])
        neck = at("neck")[0]
        return _Skeleton(axes, float(hips + _WAIST_ABOVE_HIPS * (neck[1] - hips)), neck)


def _bone_groups(body: BodyModel) -> np.ndarray:
    """[V, 4] skinning weight per vertex on the arm bones, the leg bones, the foot bones and left-side bones."""
    tpl = body.template
    names = body.joint_names
    members = np.array(
        [[n.startswith(_ARM_BONES), n.startswith(_LEG_BONES), n.startswith(_FOOT_BONES), n.endswith(".L")]
         for n in names], dtype=np.float64,
    )  # fmt: skip
    weights = tpl.skin_weights.detach().cpu().double().numpy()
    return np.einsum("vk,vkg->vg", weights, members[tpl.skin_indices.cpu().numpy()])


def _limb_coordinates(points: np.ndarray, axis: np.ndarray):
    """Cylindrical coordinates of ``points`` [N, 3] about the polyline ``axis`` [K, 3], extended past its
    ends: distance along it from its start (negative before it), angle from the front (+z; ±π/2 at the
    sides), distance from it, and the components of the offset from it toward the front and across."""
    best = np.full(len(points), np.inf)
    along = np.zeros(len(points))
    offset = np.zeros_like(points)
    direction = np.zeros_like(points)
    start = 0.0
    last = len(axis) - 2
    for i, (a, b) in enumerate(itertools.pairwise(axis)):
        seg = b - a
        length = float(np.linalg.norm(seg))
        s = np.clip((points - a) @ seg / length**2, -np.inf if i == 0 else 0.0, np.inf if i == last else 1.0)
        o = points - (a + s[:, None] * seg)
        dist = np.linalg.norm(o, axis=1)
        closer = dist < best
        best[closer], along[closer], offset[closer] = dist[closer], start + s[closer] * length, o[closer]
        direction[closer] = seg / length
        start += length
    forward = np.array([0.0, 0.0, 1.0]) - direction[:, 2:3] * direction
    forward /= np.linalg.norm(forward, axis=1, keepdims=True)
    side = np.cross(direction, forward)
    front, across = np.einsum("nd,nd->n", offset, forward), np.einsum("nd,nd->n", offset, side)
    return along, np.arctan2(across, front), best, front, across


@dataclass(frozen=True)
class _Layout:
    """Where each of N points falls: its limb (index into :data:`_LIMBS`), its coordinates on that limb
    (:func:`_limb_coordinates`), its height, the region it is in (masks), the height of the neckline
    at its angle about the torso, and where the garment on its limb ends (the sleeve or the trouser
    leg, as a distance along the limb; 0 on the torso)."""

    limb: np.ndarray
    along: np.ndarray
    angle: np.ndarray
    radius: np.ndarray
    front: np.ndarray
    across: np.ndarray
    y: np.ndarray
    shirt: np.ndarray
    trousers: np.ndarray
    shoes: np.ndarray
    neckline: np.ndarray
    end: np.ndarray

    @property
    def on_arm(self) -> np.ndarray:
        return (self.limb == 1) | (self.limb == 2)

    @property
    def on_leg(self) -> np.ndarray:
        return self.limb >= 3


def _layout(points: np.ndarray, groups: np.ndarray, skeleton: _Skeleton) -> _Layout:
    arm, leg, foot, left = (groups[:, k] for k in range(4))
    limb = np.where(arm > 0.5, np.where(left > 0.5, 1, 2), np.where(leg > 0.5, np.where(left > 0.5, 3, 4), 0))
    n = len(points)
    along, angle, radius, front, across, end = (np.zeros(n) for _ in range(6))
    for k, name in enumerate(_LIMBS):
        pick = limb == k
        along[pick], angle[pick], radius[pick], front[pick], across[pick] = _limb_coordinates(
            points[pick], skeleton.axes[name]
        )
        lengths = np.linalg.norm(np.diff(skeleton.axes[name], axis=0), axis=1)
        if name != "torso":
            end[pick] = _SLEEVE * lengths[0] if name.startswith("arm") else lengths.sum() - _HEM_ABOVE_ANKLE
    y = points[:, 1]
    # The crew neckline, by the angle about the neck joint: lowest at the front, highest at the back;
    # it rises toward the sides, so the shirt covers the shoulders (and not the chin).
    dx, dz = points[:, 0] - skeleton.neck[0], points[:, 2] - skeleton.neck[2]
    neckline = skeleton.neck[1] - 0.02 - 0.045 * ((1.0 + np.cos(np.arctan2(dx, dz))) / 2.0) ** 1.5
    neckline += 2.0 * np.maximum(np.abs(dx) - 0.07, 0.0)
    on_arm, on_leg = (limb == 1) | (limb == 2), limb >= 3
    shirt = (~on_arm & (y >= skeleton.waist) & (y < neckline)) | (on_arm & (along <= end))
    shoes = (on_leg & (along > end)) | ((foot > 0.5) & (y < skeleton.waist))
    trousers = (y < skeleton.waist) & ~on_arm & ~shoes
    return _Layout(limb, along, angle, radius, front, across, y, shirt, trousers, shoes, neckline, end)


def _band(distance: np.ndarray, half_width: float) -> np.ndarray:
    """1 on a line ``half_width`` metres either side of ``distance`` = 0, anti-aliased over a millimetre."""
    return np.clip((half_width - np.abs(distance)) / 0.001 + 0.5, 0.0, 1.0)


def _mix(color: np.ndarray, target, amount: np.ndarray) -> np.ndarray:
    return color + (np.asarray(target, np.float64) - color) * np.clip(amount, 0.0, 1.0)[:, None]


def _panel_uv(lay: _Layout) -> tuple[np.ndarray, np.ndarray]:
    """Fabric coordinates (metres) of the panel each point is on: front and back panels of every limb
    meet at the side seams, so the print jumps only where a garment has a seam."""
    back = np.abs(lay.angle) > np.pi / 2
    angle = np.where(back, lay.angle - np.sign(lay.angle) * np.pi, lay.angle)
    return lay.radius * angle + 0.7 * back + 1.3 * lay.limb, lay.along


def _sample(image: np.ndarray, u: np.ndarray, v: np.ndarray, per_metre: float) -> np.ndarray:
    """Bilinear, repeating samples [N, 3] of ``image`` [H, W, 3] at (u, v) metres."""
    h, w = image.shape[:2]
    n, row = len(u), 4096  # remap's maps are images (under 32767 on a side): lay the points out in rows
    pad = -n % row
    x = np.pad(np.mod(u * per_metre, w), (0, pad)).astype(np.float32).reshape(-1, row)
    y = np.pad(np.mod(-v * per_metre, h), (0, pad)).astype(np.float32).reshape(-1, row)
    out = cv2.remap(image, x, y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP).reshape(-1, 3)
    return out[:n].astype(np.float64)


def _denim(size: int, seed: int) -> np.ndarray:
    """[size, size, 3] indigo with mottling and slubs along v (a repeating denim swatch)."""
    mottle = textures.noise((size, size), 6, seed, octaves=3)
    slubs = cv2.resize(textures.noise((size, size // 8), size / 64, seed + 1, octaves=2), (size, size))
    shade = 1.0 + 0.1 * mottle + 0.08 * slubs
    return np.clip(np.asarray(_DENIM, np.float32) * shade[..., None], 0, 1).astype(np.float32)


def _paint_shirt(color: np.ndarray, lay: _Layout, fabric: np.ndarray, armholes: np.ndarray) -> np.ndarray:
    """The print on every panel (the fabric's height is one metre, as for the garment templates), rib
    bands at the neck and the sleeves' ends, seams where panels meet and around the armholes."""
    s = lay.shirt
    u, v = _panel_uv(lay)
    color[s] = _sample(fabric, u[s], v[s], fabric.shape[0])
    rib = np.where(lay.on_arm, lay.along > lay.end - _RIB, lay.y > lay.neckline - _RIB)
    color[s & rib] = _SHIRT_RIB
    seam = np.maximum(_band(lay.front, _SEAM), armholes) * s
    return _mix(color, color * 0.55, seam)


def _paint_trousers(color: np.ndarray, lay: _Layout, waist: float, seed: int) -> np.ndarray:
    """Denim, lighter down the front of the thighs; a waistband with belt loops and a button; seams with
    topstitching, the fly's J-stitch, pocket openings at the front and patch pockets at the back; hems."""
    t = lay.trousers
    u, v = _panel_uv(lay)
    c = _sample(_denim(512, seed), u[t], v[t], 1024.0)
    y, along, front, across, angle, radius = (
        lay.y[t],
        lay.along[t],
        lay.front[t],
        lay.across[t],
        lay.angle[t],
        lay.radius[t],
    )
    torso, legs = lay.limb[t] == 0, lay.on_leg[t]
    fade = legs * np.maximum(np.cos(angle), 0.0) ** 2 * np.exp(-(((along - 0.2) / 0.16) ** 2))
    c = _mix(c, (0.55, 0.62, 0.72), 0.45 * fade)
    top = waist - y  # depth below the waistband's top
    arc = radius * np.abs(angle)  # around the body from the front centre line
    back_arc = radius * (np.pi - np.abs(angle))  # … from the back centre line
    band = top < _WAISTBAND
    c[band] *= 0.85
    for loop in (np.abs(arc - 0.12) < 0.006, np.abs(arc - 0.2) < 0.006, np.abs(back_arc - 0.03) < 0.006):
        c[band & torso & loop] *= 0.7
    c[torso & (front > 0) & (np.hypot(across, top - _WAISTBAND / 2) < 0.008)] = _BUTTON
    seams = _band(front, _SEAM)
    stitches = _band(top - 0.006, _STITCH) + _band(top - _WAISTBAND + 0.006, _STITCH)
    stitches += (front < 0) * _band(np.abs(front) - _STITCH_OFFSET, _STITCH)
    fly = torso & (front > 0) & (top > _WAISTBAND) & (top < 0.17)
    seams += fly * _band(across, _SEAM)
    stitches += fly * _band(across - 0.035 * np.sqrt(np.clip((0.17 - top) / 0.035, 0.0, 1.0)), _STITCH)
    side = radius * np.pi / 2
    opening = np.hypot((arc - side) / 0.12, top / 0.1)
    seams += (torso & (front > 0) & (arc < side)) * _band(opening - 1.0, 0.02)
    patch = torso & (front < 0) & (top > 0.06) & (top < 0.19) & (np.abs(back_arc - 0.1) < 0.065)
    inset = np.minimum(np.abs(np.abs(back_arc - 0.1) - 0.065), np.minimum(np.abs(top - 0.06), np.abs(top - 0.19)))
    stitches += patch * _band(inset - _STITCH_OFFSET, _STITCH)
    seams += patch * _band(inset, _SEAM * 0.6)
    stitches += legs * _band(along - (lay.end[t] - _TROUSER_HEM), _STITCH)
    c = _mix(c, c * 0.5, seams)
    color[t] = _mix(c, _THREAD, 0.9 * stitches)
    return color


def _paint_shoes(color: np.ndarray, lay: _Layout) -> np.ndarray:
    """Dark shoes with a light sole (the lowest 1.8 cm of the feet)."""
    s = lay.shoes
    if s.any():
        sole = lay.y[s] < lay.y[s].min() + 0.018
        color[s] = np.where(sole[:, None], _SOLE, _SHOE)
    return color


def _labels(lay: _Layout, label_map: Mapping[str, int]) -> np.ndarray:
    out = np.full(len(lay.y), label_map["body"], np.uint8)
    out[lay.shirt] = label_map["upper_garment"]
    out[lay.trousers] = label_map["lower_garment"]
    out[lay.shoes] = label_map["shoes"]
    return out


def paint_outfit(
    body: BodyModel,
    appearance: AnnyAppearance,
    skin: np.ndarray,
    fabric: np.ndarray,
    label_map: Mapping[str, int],
    seed: int = 0,
) -> Outfit:
    """Paint a t-shirt of ``fabric``'s print, denim trousers and shoes over the ``skin`` texture.

    Args:
        body: the body model; regions are laid out on its canonical template (``BodyModel.template``).
        appearance: its UV layout (:func:`~.anny_appearance.anny_appearance`).
        skin: [H, W, 3] float32 sRGB body texture in that layout (e.g. ``dressing.skin_texture``).
        fabric: [h, 2h, 3] float32 sRGB print (``dressing.fabric_texture``; its height is one metre).
        label_map: class name → label value; must name every one of :data:`OUTFIT_LABELS`.
        seed: of the denim's mottling.
    """
    missing = [name for name in OUTFIT_LABELS if name not in label_map]
    if missing:
        raise ValueError(f"label_map: expected the classes {OUTFIT_LABELS}, missing {missing}")
    if skin.ndim != 3 or skin.shape[2] != 3 or fabric.ndim != 3 or fabric.shape[2] != 3:
        raise ValueError(f"skin, fabric: expected [H, W, 3] images, got {skin.shape} and {fabric.shape}")
    tpl = body.template
    verts = tpl.verts.detach().cpu().double().numpy()
    faces = tpl.faces.cpu().numpy()
    groups = _bone_groups(body)
    skeleton = _Skeleton.of(body)
    size = (skin.shape[1], skin.shape[0])
    positions, covered = uv_positions(verts, faces, appearance.uvs, appearance.uv_faces, size)
    # Bone-group weights per texel, baked the way positions are (the first three, then the last).
    baked = [uv_positions(groups[:, k : k + 3], faces, appearance.uvs, appearance.uv_faces, size)[0] for k in (0, 1)]
    texel_groups = np.concatenate([baked[0], baked[1][..., 2:]], axis=-1)[covered].astype(np.float64)
    points = positions[covered].astype(np.float64)
    lay = _layout(points, texel_groups, skeleton)
    # The armholes: texels whose 3×3 neighbourhood holds an arm and the torso (inside the shirt).
    limb_map = np.full(covered.shape, -1, np.float32)
    limb_map[covered] = lay.limb
    kernel = np.ones((3, 3), np.uint8)
    highest = cv2.dilate(limb_map, kernel)
    lowest = cv2.erode(np.where(covered, limb_map, 99.0).astype(np.float32), kernel)
    armholes = (highest != lowest)[covered].astype(np.float64)
    color = skin[covered].astype(np.float64)
    color = _paint_shirt(color, lay, fabric, armholes)
    color = _paint_trousers(color, lay, skeleton.waist, seed)
    color = _paint_shoes(color, lay)
    texture = skin.copy()
    texture[covered] = np.clip(color, 0.0, 1.0)
    labels = np.zeros(covered.shape, np.uint8)
    labels[covered] = _labels(lay, label_map)
    # Past the UV islands the label is the nearest island's (majority of the neighbours, as the
    # texture's colours are averaged), so a lookup at an island's border never reads background.
    classes = np.array([label_map[name] for name in OUTFIT_LABELS], np.uint8)
    onehot = (labels[..., None] == classes).astype(np.float32)
    grown_labels = classes[dilate(onehot, covered, 4).argmax(-1)]
    labels = np.where(covered, labels, grown_labels)
    vertex_labels = _labels(_layout(verts, groups, skeleton), label_map)
    return Outfit(dilate(texture, covered, 4), labels, vertex_labels)


__all__ = ["OUTFIT_LABELS", "Outfit", "paint_outfit"]
