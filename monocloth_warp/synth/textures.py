"""Procedural textures with real detail for synthetic subjects: fabrics, skin, hair, face and hands.

Every function is deterministic (seeded) and returns float32 sRGB images [H, W, 3] in [0, 1] (or
paints into one in place). Fabrics tile seamlessly when their period divides the size. Face and hand
detail is placed by 3D position: bake the body's UV layout with
:func:`monocloth_warp.kernels.uvbake.uv_positions` and pass the texel positions with a head frame or
fingertip positions, so features land where they belong whatever the UV layout.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from monocloth_warp.kernels.uvbake import uv_positions

Color = Sequence[float]

SKIN_TONES: dict[str, tuple[float, float, float]] = {
    "light": (0.93, 0.76, 0.65),
    "medium": (0.80, 0.60, 0.46),
    "tan": (0.67, 0.48, 0.35),
    "brown": (0.48, 0.33, 0.23),
    "dark": (0.32, 0.22, 0.16),
}


def noise(size: tuple[int, int], cells: float, seed: int, octaves: int = 4) -> np.ndarray:
    """[H, W] smooth fractal value noise in about [-1, 1]; ``cells`` = features across the width.

    Tiles seamlessly: each octave is a random periodic grid upsampled with wrap-around cubic interpolation.
    """
    w, h = size
    rng = np.random.default_rng(seed)
    out = np.zeros((h, w), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        gw = max(2, round(cells * 2**o))
        gh = max(2, round(gw * h / w))
        grid = rng.uniform(-1, 1, (gh, gw)).astype(np.float32)
        tiled = np.tile(grid, (3, 3))
        up = cv2.resize(tiled, (3 * w, 3 * h), interpolation=cv2.INTER_CUBIC)[h : 2 * h, w : 2 * w]
        out += amp * up
        total += amp
        amp *= 0.5
    return out / total


def _mix(a: np.ndarray, b: Color | np.ndarray, t: np.ndarray) -> np.ndarray:
    return a + (np.asarray(b, np.float32) - a) * t[..., None]


def _smoothstep(e0: float, e1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _weave(size: tuple[int, int], seed: int, strength: float) -> np.ndarray:
    """[H, W] multiplicative cloth grain: a fine thread pattern plus slubs."""
    w, h = size
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    threads = 0.5 + 0.25 * (np.sin(np.pi * x) ** 2 + np.sin(np.pi * y) ** 2)
    slub = noise(size, w / 24, seed, octaves=2)
    return (1.0 - strength * (1.0 - threads) + 0.5 * strength * slub).astype(np.float32)


def stripes(
    size: tuple[int, int] = (512, 512),
    colors: Sequence[Color] = ((0.1, 0.2, 0.45), (0.92, 0.9, 0.85)),
    period: int = 32,
    vertical: bool = False,
    seed: int = 0,
) -> np.ndarray:
    """Stripes cycling through ``colors``, equal widths, repeating every ``period`` texels (horizontal
    bands unless ``vertical``), on cloth grain."""
    w, h = size
    coord = np.arange(w if vertical else h, dtype=np.float32)
    band = np.minimum(((coord % period) / period * len(colors)).astype(int), len(colors) - 1)
    row = np.asarray(colors, np.float32)[band]
    img = np.broadcast_to(row[None, :, :] if vertical else row[:, None, :], (h, w, 3)).copy()
    img = cv2.GaussianBlur(img, (0, 0), 0.6)
    return np.clip(img * _weave(size, seed, 0.12)[..., None], 0, 1).astype(np.float32)


def checks(
    size: tuple[int, int] = (512, 512),
    base: Color = (0.75, 0.12, 0.12),
    line: Color = (0.1, 0.1, 0.12),
    accent: Color = (0.95, 0.85, 0.3),
    period: int = 64,
    seed: int = 0,
) -> np.ndarray:
    """A tartan/gingham check: crossing bands of ``line`` and thin ``accent`` lines on ``base``."""
    w, h = size
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    u, v = (x % period) / period, (y % period) / period
    band_u = ((u > 0.15) & (u < 0.4)).astype(np.float32)
    band_v = ((v > 0.15) & (v < 0.4)).astype(np.float32)
    thin = ((np.abs(u - 0.7) < 0.03) | (np.abs(v - 0.7) < 0.03)).astype(np.float32)
    img = np.broadcast_to(np.asarray(base, np.float32), (h, w, 3)).copy()
    img = _mix(img, line, 0.55 * band_u + 0.55 * band_v)
    img = _mix(img, accent, 0.8 * thin)
    img = cv2.GaussianBlur(img, (0, 0), 0.6)
    return np.clip(img * _weave(size, seed, 0.15)[..., None], 0, 1).astype(np.float32)


def floral_print(
    size: tuple[int, int] = (512, 512),
    base: Color = (0.12, 0.3, 0.28),
    petals: Color = (0.95, 0.75, 0.8),
    centre: Color = (0.98, 0.85, 0.25),
    count: int = 40,
    radius: float = 18.0,
    seed: int = 0,
) -> np.ndarray:
    """Scattered five-petal flowers (a print) of ``radius`` texels on ``base``; tiles seamlessly."""
    w, h = size
    rng = np.random.default_rng(seed)
    img = np.broadcast_to(np.asarray(base, np.float32), (h, w, 3)).copy()
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    for _ in range(count):
        cx, cy, rot = rng.uniform(0, w), rng.uniform(0, h), rng.uniform(0, 2 * np.pi)
        r = radius * rng.uniform(0.7, 1.3)
        dx = (x - cx + w / 2) % w - w / 2  # wrap so prints tile
        dy = (y - cy + h / 2) % h - h / 2
        dist, ang = np.hypot(dx, dy), np.arctan2(dy, dx)
        edge = r * (0.55 + 0.45 * np.abs(np.cos(2.5 * (ang - rot))))
        img = _mix(img, petals, _smoothstep(edge + 1.0, edge - 1.0, dist))
        img = _mix(img, centre, _smoothstep(0.28 * r + 1.0, 0.28 * r - 1.0, dist))
    return np.clip(img * _weave(size, seed, 0.1)[..., None], 0, 1).astype(np.float32)


def skin(size: tuple[int, int] = (1024, 1024), tone: str | Color = "medium", seed: int = 0) -> np.ndarray:
    """Skin: a tone (a :data:`SKIN_TONES` name or sRGB) with blotchy redness, freckle-scale noise and pores."""
    base = np.asarray(SKIN_TONES[tone] if isinstance(tone, str) else tone, np.float32)
    w, h = size
    img = np.broadcast_to(base, (h, w, 3)).copy()
    blotch = noise(size, 6, seed, octaves=3)
    img = _mix(img, base * np.array([1.05, 0.85, 0.85], np.float32), 0.5 * np.clip(blotch, 0, 1))
    img *= (1.0 + 0.06 * noise(size, 40, seed + 1, octaves=3))[..., None]
    pores = noise(size, w / 6, seed + 2, octaves=1)
    img *= (1.0 - 0.05 * np.clip(pores, 0, 1))[..., None]
    return np.clip(img, 0, 1).astype(np.float32)


def hair(size: tuple[int, int] = (512, 512), color: Color = (0.16, 0.1, 0.06), seed: int = 0) -> np.ndarray:
    """Hair: fine strands along the texture's v axis with lighter and darker locks."""
    w, h = size
    rng = np.random.default_rng(seed)
    strands = cv2.resize(rng.uniform(-1, 1, (4, w)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    locks = noise(size, 8, seed + 1, octaves=2)
    shade = 1.0 + 0.25 * strands + 0.2 * locks
    return np.clip(np.asarray(color, np.float32) * shade[..., None], 0, 1).astype(np.float32)


@dataclass(frozen=True)
class HeadFrame:
    """Where the face is: head centre (world), unit ``forward`` (out of the face) and ``up``, and the
    head's radius in metres (features are laid out for 0.09 m and scaled). ``height_scale`` stretches
    the layout vertically on top of that (eyes 0.057 m above the mouth at 1), to fit a given face."""

    centre: Color
    forward: Color = (0.0, 0.0, 1.0)
    up: Color = (0.0, 1.0, 0.0)
    radius: float = 0.09
    height_scale: float = 1.0


def _head_coords(positions: np.ndarray, head: HeadFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Texel positions in the head frame (x toward image right seen from the front, y up, z out of the
    face), scaled to a 0.09 m head."""
    fwd = np.asarray(head.forward, np.float32)
    fwd = fwd / np.linalg.norm(fwd)
    up = np.asarray(head.up, np.float32)
    up = up - fwd * (up @ fwd)
    up = up / np.linalg.norm(up)
    right = np.cross(up, fwd)
    rel = (positions - np.asarray(head.centre, np.float32)) / (head.radius / 0.09)
    return rel @ right, (rel @ up) / head.height_scale, rel @ fwd


def _ellipse(x: np.ndarray, y: np.ndarray, cx: float, cy: float, rx: float, ry: float, soft: float) -> np.ndarray:
    d = np.sqrt(((x - cx) / rx) ** 2 + ((y - cy) / ry) ** 2)
    return _smoothstep(1.0 + soft, 1.0 - soft, d)


def paint_face(
    texture: np.ndarray,
    positions: np.ndarray,
    covered: np.ndarray,
    head: HeadFrame,
    *,
    iris: Color = (0.28, 0.18, 0.1),
    brows: Color = (0.12, 0.08, 0.05),
    lips: Color = (0.62, 0.3, 0.3),
) -> np.ndarray:
    """Paint eyes (sclera, iris, pupil, lid line), brows, lips, nostrils and cheek colour in place.

    ``positions``/``covered`` are the baked texel positions of the mesh (``uv_positions``); texels
    are painted by their place in the head frame (front hemisphere only). Returns ``texture``.
    """
    x, y, z = _head_coords(positions, head)
    front = covered & (z > 0.02)
    if not front.any():
        return texture
    sel = np.flatnonzero(front.reshape(-1))
    flat = texture.reshape(-1, 3)
    px, py = x.reshape(-1)[sel], y.reshape(-1)[sel]
    col = flat[sel]
    col = _mix(
        col, col * np.array([1.08, 0.82, 0.82], np.float32), 0.5 * _ellipse(px, py, 0.04, -0.02, 0.02, 0.016, 0.8)
    )
    col = _mix(
        col, col * np.array([1.08, 0.82, 0.82], np.float32), 0.5 * _ellipse(px, py, -0.04, -0.02, 0.02, 0.016, 0.8)
    )
    for side in (-1.0, 1.0):
        ex = side * 0.032
        col = _mix(col, (0.93, 0.92, 0.88), _ellipse(px, py, ex, 0.012, 0.012, 0.0055, 0.15))
        col = _mix(
            col,
            iris,
            _ellipse(px, py, ex, 0.012, 0.0052, 0.0052, 0.15) * _ellipse(px, py, ex, 0.012, 0.012, 0.0055, 0.05),
        )
        col = _mix(col, (0.03, 0.03, 0.03), _ellipse(px, py, ex, 0.012, 0.0022, 0.0022, 0.2))
        lid = _ellipse(px, py, ex, 0.0165, 0.0125, 0.0016, 0.3)
        col = _mix(col, (0.1, 0.06, 0.05), 0.8 * lid)
        arch = 0.028 + 0.004 * (1 - ((px - side * 0.034) / 0.018) ** 2)
        brow = _smoothstep(0.0032, 0.0018, np.abs(py - arch)) * _smoothstep(0.021, 0.017, np.abs(px - side * 0.033))
        col = _mix(col, brows, 0.9 * brow)
        col = _mix(col, col * 0.55, _ellipse(px, py, side * 0.008, -0.024, 0.0045, 0.003, 0.4))
    mouth_y = -0.045
    col = _mix(col, lips, _ellipse(px, py, 0.0, mouth_y, 0.022, 0.0075, 0.2))
    col = _mix(col, (0.25, 0.08, 0.08), _smoothstep(0.0014, 0.0006, np.abs(py - mouth_y)) * (np.abs(px) < 0.02))
    flat[sel] = col
    return texture


def paint_hair(
    texture: np.ndarray,
    positions: np.ndarray,
    covered: np.ndarray,
    head: HeadFrame,
    *,
    color: Color = (0.16, 0.1, 0.06),
    hairline: float = 0.045,
    seed: int = 0,
) -> np.ndarray:
    """Paint a short haircut in place: the scalp above ``hairline`` metres (in front, falling to the
    ears at the sides) and the back of the head down to the nape, with strand texture."""
    x, y, z = _head_coords(positions, head)
    # The crown is about 0.12 m above and the back of the skull 0.1 m behind the centre.
    near = covered & (np.sqrt(x**2 + y**2 + z**2) < 0.17)
    # The hairline drops from the forehead to ear level toward the sides and back of the head.
    side = np.clip(1.0 - z / 0.09, 0.0, 2.0) / 2.0
    line = hairline - side * (hairline + 0.03)
    amount = _smoothstep(line - 0.004, line + 0.004, y) * near
    strands = hair((texture.shape[1], texture.shape[0]), color, seed)
    pick = amount > 0
    texture[pick] = _mix(texture[pick], strands[pick], amount[pick])
    return texture


def paint_hands(
    texture: np.ndarray,
    positions: np.ndarray,
    covered: np.ndarray,
    fingertips: np.ndarray,
    finger_dirs: np.ndarray,
    nail_normals: np.ndarray,
    *,
    nail: Color = (0.93, 0.72, 0.7),
    creases: np.ndarray | None = None,
    crease_dirs: np.ndarray | None = None,
    crease: Color = (0.45, 0.28, 0.22),
) -> np.ndarray:
    """Paint fingernails (and optional knuckle creases) in place, placed by 3D position.

    Args:
        fingertips, finger_dirs, nail_normals: [K, 3] each: tip positions, unit directions along
            the last phalanx toward the tip, and unit normals of the nail (back of the finger).
        creases, crease_dirs: [J, 3] joint positions and finger directions for crease lines.
    """
    flat, pos = texture.reshape(-1, 3), positions.reshape(-1, 3)
    ok = covered.reshape(-1)
    for tip, axis, normal in zip(
        np.asarray(fingertips), np.asarray(finger_dirs), np.asarray(nail_normals), strict=True
    ):
        centre = tip - 0.007 * axis
        side = np.cross(axis, normal)
        rel = pos - centre
        a, s, nn = rel @ axis, rel @ side, rel @ normal
        shape = _ellipse(a, s, 0.0, 0.0, 0.0065, 0.0048, 0.15) * (nn > -0.002) * ok
        pick = shape > 0
        flat[pick] = _mix(flat[pick], nail, 0.85 * shape[pick])
        rim = _smoothstep(0.0015, 0.0, np.abs(a - 0.0055)) * shape
        flat[rim > 0] = _mix(flat[rim > 0], (0.97, 0.95, 0.92), 0.7 * rim[rim > 0])
    if creases is not None:
        for joint, axis in zip(np.asarray(creases), np.asarray(crease_dirs), strict=True):
            rel = pos - joint
            along = rel @ axis
            radial = np.linalg.norm(rel - along[:, None] * axis, axis=1)
            line = _smoothstep(0.0012, 0.0004, np.abs(along)) * (radial < 0.014) * ok
            pick = line > 0
            flat[pick] = _mix(flat[pick], crease, 0.6 * line[pick])
    return texture


def body_texture(
    verts,
    faces,
    uvs,
    uv_faces,
    *,
    head: HeadFrame | None = None,
    fingertips: np.ndarray | None = None,
    finger_dirs: np.ndarray | None = None,
    nail_normals: np.ndarray | None = None,
    size: tuple[int, int] = (1024, 1024),
    tone: str | Color = "medium",
    hair_color: Color | None = (0.16, 0.1, 0.06),
    seed: int = 0,
) -> np.ndarray:
    """A complete skin texture for a body mesh's UV layout: skin, then face and hair on the head and
    nails on the fingertips (placed by 3D position on ``verts``, e.g. the canonical body), dilated
    past the UV islands' borders.

    Args:
        verts [V, 3], faces [F, 3], uvs [T, 2], uv_faces [F, 3] (or None): the body and its UV layout.
        head: where the face is (None: no face or hair). fingertips, finger_dirs, nail_normals:
            [K, 3] each (None: no nails); see :func:`paint_hands`.
        size: texture (width, height). hair_color: None for no hair.
    """
    positions, covered = uv_positions(verts, faces, uvs, uv_faces, size)
    tex = skin(size, tone, seed)
    if head is not None:
        paint_face(tex, positions, covered, head)
        if hair_color is not None:
            paint_hair(tex, positions, covered, head, color=hair_color, seed=seed + 1)
    if fingertips is not None:
        paint_hands(tex, positions, covered, fingertips, finger_dirs, nail_normals)
    return dilate(tex, covered, 4)


def dilate(texture: np.ndarray, covered: np.ndarray, pixels: int = 4) -> np.ndarray:
    """Extend a texture ``pixels`` texels beyond its covered area (so bilinear lookups at UV seams
    do not mix in the background); [H, W, C] float, covered [H, W] bool."""
    out, have = texture.copy(), covered.copy()
    kernel = np.ones((3, 3), np.float32)
    for _ in range(pixels):
        weight = cv2.filter2D(have.astype(np.float32), -1, kernel, borderType=cv2.BORDER_CONSTANT)
        total = cv2.filter2D(
            np.where(have[..., None], out, 0.0).astype(np.float32), -1, kernel, borderType=cv2.BORDER_CONSTANT
        )
        grow = (~have) & (weight > 0)
        if total.ndim == 2:
            total = total[..., None]
        out[grow] = (total[grow] / weight[grow][:, None]).reshape(out[grow].shape)
        have = have | grow
    return out
