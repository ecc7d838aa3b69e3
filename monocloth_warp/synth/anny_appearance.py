"""What the renderer needs of an Anny body beyond the body model: its UV layout, and where its eyes,
head and fingertips are, so that procedural textures paint a face and nails in the right places.

The body model (:mod:`monocloth_warp.body`) carries geometry and skinning only. Anny's UVs and its
UV part map (eyeballs, eye and mouth cavities, head, hands, feet) come from one instantiation of
``anny.Anny()``, cached compactly beside the body models (``$MONOCLOTH_CACHE_DIR/body/``). They
depend on Anny's topology only, never on the phenotype, so they hold vertex indices, and positions
are taken on whichever canonical template they are used with.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from monocloth_warp.body import BodyModel, anny_model, cache

from .textures import HeadFrame

# Anny UV part-map regions kept (names of anny/data/segmentation/body_parts_segmentation.yaml).
REGIONS = ("head", "eye_front.L", "eye_back.L", "eye_front.R", "eye_back.R", "mouth_cavity", "foot.L", "foot.R")
# Width over height of textures for the repacked layout (the body's square plus a strip for the eyes).
ATLAS_ASPECT = 1.25
# Entry layout version (bump when the arrays change).
_VERSION = 1


@dataclass(frozen=True)
class AnnyAppearance:
    """Anny's UV layout, repacked for one texture, and its UV part-map regions.

    Anny gives both eyeballs the same small UV island (about 13 texels across at 1024²), so a
    texture painted by 3D position could not tell the eyes apart. Here the body keeps its layout,
    squeezed into the left ``1 / ATLAS_ASPECT`` of the texture, and each eyeball gets its own
    island in the strip on the right; textures for it are :data:`ATLAS_ASPECT` times as wide as tall.

    Attributes:
        uvs: [T, 2] float32 texture coordinates (u right, v up).
        uv_faces: [F, 3] int64 indices into ``uvs``, row for row the triangles of
            ``BodyModel.template.faces``.
        eye_faces: [F] bool, the eyeballs' triangles.
        regions: region name (:data:`REGIONS`) → int64 vertex indices.
    """

    uvs: np.ndarray
    uv_faces: np.ndarray
    eye_faces: np.ndarray
    regions: dict[str, np.ndarray]

    def texture_size(self, height: int) -> tuple[int, int]:
        """``(width, height)`` of a texture of this layout ``height`` texels tall."""
        return round(ATLAS_ASPECT * height), height


def _build() -> tuple[dict[str, np.ndarray], dict]:
    from anny.face_segmentation import get_face_segmentation_mask

    model = anny_model.instantiate_anny()
    faces = model.faces.cpu().numpy()
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"Anny model: expected triangle faces [F, 3], got {list(faces.shape)}")
    arrays = {
        "uvs": model.texture_coordinates.detach().cpu().numpy().astype(np.float32),
        "uv_faces": model.face_texture_coordinate_indices.cpu().numpy().astype(np.int64),
        "faces": faces.astype(np.int64),
    }
    for name in REGIONS:
        mask = get_face_segmentation_mask(model, [name]).cpu().numpy()
        arrays[f"region_{name}"] = np.unique(faces[mask].reshape(-1)).astype(np.int64)
    return arrays, {"regions": list(REGIONS)}


def _repack(uvs: np.ndarray, uv_faces: np.ndarray, eyes: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The body's UVs squeezed left, and a square island per eye (``eyes``: [F] bool masks) stacked
    at the top of the right-hand strip, each a quarter of the texture's height."""
    body = uvs.copy()
    body[:, 0] /= ATLAS_ASPECT
    strip = 1.0 - 1.0 / ATLAS_ASPECT  # width of the strip, in u
    out_uvs, out_faces = [body], uv_faces.copy()
    count = len(body)
    for k, faces in enumerate(eyes):
        used = np.unique(uv_faces[faces])
        local = uvs[used]
        lo, extent = local.min(0), float((local.max(0) - local.min(0)).max())
        unit = 0.05 + 0.9 * (local - lo) / extent  # [0, 1]² with a margin for bilinear lookups
        island = np.stack([1.0 / ATLAS_ASPECT + strip * unit[:, 0], 1.0 - 0.25 * (k + 1) + 0.25 * unit[:, 1]], 1)
        remap = np.full(len(uvs), -1, np.int64)
        remap[used] = count + np.arange(len(used))
        out_faces[faces] = remap[uv_faces[faces]]
        out_uvs.append(island.astype(np.float32))
        count += len(used)
    return np.concatenate(out_uvs), out_faces


def anny_appearance(body: BodyModel) -> AnnyAppearance:
    """Anny's UVs (repacked, see :class:`AnnyAppearance`) and part-map regions for an Anny ``body``.

    The first call on a machine instantiates Anny (seconds once Anny's own cache exists); later
    calls read a ~0.5 MB cache entry. Raises ``ValueError`` for another body model or when Anny's
    triangles differ from the body model's (another Anny version than the model was built with).
    """
    if body.name != "anny":
        raise ValueError(f"body: expected an Anny body model, got {body.name!r}")
    key = cache.cache_key(model="anny-appearance", version=anny_model.anny_version(), layout=_VERSION, regions=REGIONS)
    arrays, _ = cache.cached(cache.cache_root() / "body" / f"anny-appearance-{key}.npz", _build)
    faces = arrays["faces"]
    if not np.array_equal(faces, body.template.faces.cpu().numpy()):
        raise ValueError("body: its triangles differ from Anny's UV layout (an Anny version mismatch?)")
    regions = {name: arrays[f"region_{name}"] for name in REGIONS}
    eyes = [
        np.isin(faces, np.concatenate([regions[f"eye_front.{side}"], regions[f"eye_back.{side}"]])).all(1)
        for side in ("L", "R")
    ]
    uvs, uv_faces = _repack(arrays["uvs"], arrays["uv_faces"], eyes)
    return AnnyAppearance(uvs, uv_faces, eyes[0] | eyes[1], regions)


def head_frame(verts: np.ndarray, appearance: AnnyAppearance) -> HeadFrame:
    """The :class:`~.textures.HeadFrame` of a canonical Anny template (facing +z, y up).

    :func:`~.textures.paint_face` lays eyes out ±0.032 m apart, 0.012 m above the frame's centre,
    and the mouth 0.045 m below it, on a 0.09 m head; the frame is scaled (and stretched
    vertically) so that they land on Anny's eyeballs and the front of its mouth, with its centre at
    the depth of the head's bounding-box centre.
    """
    eyes = [verts[appearance.regions[f"eye_front.{side}"]].mean(0) for side in ("L", "R")]
    mouth = verts[appearance.regions["mouth_cavity"]]
    lips = mouth[mouth[:, 2] > mouth[:, 2].max() - 0.004, 1].mean()  # the front of the mouth opening
    head = verts[appearance.regions["head"]]
    scale = 0.5 * float(np.linalg.norm(eyes[0] - eyes[1])) / 0.032
    mid = 0.5 * (eyes[0] + eyes[1])
    stretch = float(mid[1] - lips) / (scale * 0.057)
    centre = (
        float(mid[0]),
        float(mid[1]) - 0.012 * scale * stretch,
        float(0.5 * (head[:, 2].min() + head[:, 2].max())),
    )
    return HeadFrame(centre=centre, radius=0.09 * scale, height_scale=stretch)


def fingertips(body: BodyModel, verts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tips, directions and nail normals ``[10, 3]`` each of the fingers of a canonical Anny template.

    A finger's tip is its vertex farthest along its last phalanx (``finger<k>-3``), among the
    vertices that phalanx moves most; its direction runs from the phalanx's joint to the tip; the
    nail faces the back of the hand, found from the index-to-little-finger direction.
    """
    dominant = body.template.skin_indices.gather(1, body.template.skin_weights.argmax(1, keepdim=True))[:, 0].numpy()
    joints = body.canonical_joints.detach().cpu().double().numpy()
    tips, dirs, normals = [], [], []
    for side, sign in (("L", 1.0), ("R", -1.0)):
        base = {k: joints[body.joint_index(f"finger{k}-1.{side}")] for k in (2, 5)}
        across = base[5] - base[2]  # index knuckle → little-finger knuckle
        for k in range(1, 6):
            bone = body.joint_index(f"finger{k}-3.{side}")
            root = joints[bone]
            pts = verts[dominant == bone]
            if len(pts) == 0:
                raise ValueError(f"body: no vertex follows finger{k}-3.{side} most, so its fingertip is unknown")
            axis = pts.mean(0) - root
            axis /= np.linalg.norm(axis)
            tip = pts[np.argmax((pts - root) @ axis)]
            axis = (tip - root) / np.linalg.norm(tip - root)
            back = sign * np.cross(axis, across)
            back -= axis * (back @ axis)
            tips.append(tip)
            dirs.append(axis)
            normals.append(back / np.linalg.norm(back))
    return np.stack(tips), np.stack(dirs), np.stack(normals)
