"""An independent renderer for synthetic subjects: ray casting against a ``wp.Mesh`` (Warp kernels).

This is deliberately *not* the Gaussian rasterizer the avatar is fitted with: ground truth comes
from exact ray–triangle hits on the meshes. Several meshes (body, garment, hair, …) are cast
together through one BVH; each has a label (or a label texture, for clothes painted onto a body),
and either a UV texture (sampled bilinearly, repeating) and/or per-vertex colours. Shading is
Lambert under one directional light plus ambient, with optional soft shadows cast by the same
meshes. One call renders, per pixel: sRGB colour, person mask, label of the mesh (or texel) hit,
camera-space depth, camera-space normal, and which mesh/face was hit.

Conventions: OpenCV camera (x right, y down, z forward), ``viewmat`` world→camera, pixel centres at
+0.5, metres; UVs with u to the right and v up (row 0 of a texture is v = 1); textures and colours
are sRGB in [0, 1], shaded in linear light. Geometry channels come from the ray through the pixel
centre; colour averages ``supersample²`` stratified rays per pixel.
"""

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import warp as wp

from .bridge import launch_tensors, warp_scope

_GAMMA = 2.2
_INV_GAMMA = wp.constant(1.0 / _GAMMA)
_SHADOW_EPS = 2e-3  # metres: start shadow rays off the surface


@dataclass(frozen=True)
class Shading:
    """Light and sampling of a render.

    ``light_dir``: world direction *toward* the light (normalised internally); ``light``: its
    intensity; ``ambient``: the unshadowed ambient term; ``background``: sRGB colour of rays that
    miss; ``shadow_samples``: rays per shaded point toward a light of angular radius
    ``light_radius_deg`` (0 = no shadows); ``supersample``: s×s colour rays per pixel.
    """

    light_dir: tuple[float, float, float] = (0.45, 0.8, 0.55)
    light: float = 0.85
    ambient: float = 0.3
    background: tuple[float, float, float] = (0.62, 0.64, 0.68)
    shadow_samples: int = 1
    light_radius_deg: float = 4.0
    supersample: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        if self.supersample < 1 or self.shadow_samples < 0:
            raise ValueError("Shading: supersample must be >= 1 and shadow_samples >= 0")


@dataclass(frozen=True)
class RenderMesh:
    """The fixed part of one mesh: topology, label and appearance (positions come per render).

    Attributes:
        faces: [F, 3] int triangles (counter-clockwise seen from outside).
        label: value written to the label channel where this mesh is hit (0 is background).
        texture: [Ht, Wt, 3] float sRGB in [0, 1], or None.
        uvs: [T, 2] texture coordinates, with ``uv_faces`` [F, 3] indexing them per triangle corner
            (default: ``faces``, i.e. one UV per vertex). Needed with a texture.
        vertex_colors: [V, 3] float sRGB in [0, 1], multiplied with the texture (default white).
        num_verts: V, the number of vertices (default: one more than the largest face index).
        label_texture: [Hl, Wl] int label values in [0, 255] in the same UV layout (nearest texel,
            repeating), written instead of ``label`` where given: clothes painted onto a body's texture
            are labelled as the garment they show. Needs ``uvs``.
    """

    faces: torch.Tensor
    label: int
    texture: torch.Tensor | None = None
    uvs: torch.Tensor | None = None
    uv_faces: torch.Tensor | None = None
    vertex_colors: torch.Tensor | None = None
    num_verts: int | None = None
    label_texture: torch.Tensor | None = None


@dataclass(frozen=True)
class RayCastOutput:
    """Per-pixel results of :meth:`RayCaster.render`, on the caster's device.

    rgb [H, W, 3] float32 sRGB in [0, 1]; mask [H, W] bool; labels [H, W] uint8; depth [H, W]
    float32 camera z (0 = miss); normals [H, W, 3] float32 camera-frame unit normals facing the
    camera (0 = miss); mesh [H, W] int32 index of the mesh hit (-1 = miss); face [H, W] int32 face of
    that mesh (-1 = miss).
    """

    rgb: torch.Tensor
    mask: torch.Tensor
    labels: torch.Tensor
    depth: torch.Tensor
    normals: torch.Tensor
    mesh: torch.Tensor
    face: torch.Tensor


@wp.func
def _sample_texture(texels: wp.array(dtype=wp.vec3), offset: int, w: int, h: int, uv: wp.vec2) -> wp.vec3:
    x = uv[0] * float(w) - 0.5
    y = (1.0 - uv[1]) * float(h) - 0.5
    x0 = wp.floor(x)
    y0 = wp.floor(y)
    fx = x - x0
    fy = y - y0
    i0 = int(x0)
    j0 = int(y0)
    i0 = ((i0 % w) + w) % w
    j0 = ((j0 % h) + h) % h
    i1 = (i0 + 1) % w
    j1 = (j0 + 1) % h
    c00 = texels[offset + j0 * w + i0]
    c10 = texels[offset + j0 * w + i1]
    c01 = texels[offset + j1 * w + i0]
    c11 = texels[offset + j1 * w + i1]
    return (1.0 - fy) * ((1.0 - fx) * c00 + fx * c10) + fy * ((1.0 - fx) * c01 + fx * c11)


@wp.func
def _uv(face: int, bu: float, bv: float, uvs: wp.array(dtype=wp.vec2), uv_faces: wp.array(dtype=wp.int32)) -> wp.vec2:
    bw = 1.0 - bu - bv
    return bu * uvs[uv_faces[3 * face]] + bv * uvs[uv_faces[3 * face + 1]] + bw * uvs[uv_faces[3 * face + 2]]


@wp.func
def _sample_label(labels: wp.array(dtype=wp.int32), offset: int, w: int, h: int, uv: wp.vec2) -> int:
    i = int(wp.floor(uv[0] * float(w)))
    j = int(wp.floor((1.0 - uv[1]) * float(h)))
    i = ((i % w) + w) % w
    j = ((j % h) + h) % h
    return labels[offset + j * w + i]


@wp.func
def _albedo(
    face: int,
    bu: float,
    bv: float,
    faces: wp.array(dtype=wp.int32),
    colors: wp.array(dtype=wp.vec3),
    uvs: wp.array(dtype=wp.vec2),
    uv_faces: wp.array(dtype=wp.int32),
    face_mesh: wp.array(dtype=wp.int32),
    tex_offset: wp.array(dtype=wp.int32),
    tex_w: wp.array(dtype=wp.int32),
    tex_h: wp.array(dtype=wp.int32),
    texels: wp.array(dtype=wp.vec3),
) -> wp.vec3:
    bw = 1.0 - bu - bv
    c = bu * colors[faces[3 * face]] + bv * colors[faces[3 * face + 1]] + bw * colors[faces[3 * face + 2]]
    m = face_mesh[face]
    if tex_w[m] > 0:
        c = wp.cw_mul(c, _sample_texture(texels, tex_offset[m], tex_w[m], tex_h[m], _uv(face, bu, bv, uvs, uv_faces)))
    return c


@wp.kernel(enable_backward=False)
def _render(
    mesh: wp.uint64,
    faces: wp.array(dtype=wp.int32),
    normals: wp.array(dtype=wp.vec3),
    colors: wp.array(dtype=wp.vec3),
    uvs: wp.array(dtype=wp.vec2),
    uv_faces: wp.array(dtype=wp.int32),
    face_mesh: wp.array(dtype=wp.int32),
    mesh_label: wp.array(dtype=wp.int32),
    mesh_first_face: wp.array(dtype=wp.int32),
    tex_offset: wp.array(dtype=wp.int32),
    tex_w: wp.array(dtype=wp.int32),
    tex_h: wp.array(dtype=wp.int32),
    texels: wp.array(dtype=wp.vec3),
    label_offset: wp.array(dtype=wp.int32),
    label_w: wp.array(dtype=wp.int32),
    label_h: wp.array(dtype=wp.int32),
    label_texels: wp.array(dtype=wp.int32),
    rot: wp.mat33,  # world→camera rotation
    origin: wp.vec3,  # camera centre, world
    intr: wp.vec4,  # fx, fy, cx, cy
    skew: float,
    light_dir: wp.vec3,  # toward the light, unit, world
    light: float,
    ambient: float,
    background: wp.vec3,  # linear
    shadow_samples: int,
    light_radius: float,  # radians
    supersample: int,
    seed: int,
    out_rgb: wp.array2d(dtype=wp.vec3),
    out_depth: wp.array2d(dtype=wp.float32),
    out_normal: wp.array2d(dtype=wp.vec3),
    out_label: wp.array2d(dtype=wp.int32),
    out_mesh: wp.array2d(dtype=wp.int32),
    out_face: wp.array2d(dtype=wp.int32),
):
    row, col = wp.tid()
    rot_t = wp.transpose(rot)
    rng = wp.rand_init(seed, row * out_rgb.shape[1] + col)
    # Two unit vectors orthogonal to the light, to spread shadow rays over its disc.
    helper = wp.vec3(0.0, 0.0, 1.0)
    if wp.abs(light_dir[2]) > 0.9:
        helper = wp.vec3(1.0, 0.0, 0.0)
    lx = wp.normalize(wp.cross(light_dir, helper))
    ly = wp.cross(light_dir, lx)
    spread = wp.tan(light_radius)

    total = wp.vec3(0.0, 0.0, 0.0)
    count = supersample * supersample
    # Sample index -1 is the pixel centre (geometry channels); 0 … count-1 are the colour samples,
    # except that with one sample per pixel the centre ray serves both.
    first = int(-1)
    if supersample == 1:
        first = 0
    for s in range(first, count):
        px = float(col) + 0.5
        py = float(row) + 0.5
        if s >= 0 and supersample > 1:
            px = float(col) + (float(s % supersample) + 0.5) / float(supersample)
            py = float(row) + (float(s / supersample) + 0.5) / float(supersample)
        yc = (py - intr[3]) / intr[1]
        xc = (px - intr[2] - skew * yc) / intr[0]
        d = wp.normalize(rot_t @ wp.vec3(xc, yc, 1.0))
        q = wp.mesh_query_ray(mesh, origin, d, 1.0e6)
        color = background
        if q.result:
            f = q.face
            bw = 1.0 - q.u - q.v
            n = wp.normalize(
                q.u * normals[faces[3 * f]] + q.v * normals[faces[3 * f + 1]] + bw * normals[faces[3 * f + 2]]
            )
            g = wp.normalize(q.normal)  # the triangle's own normal
            if wp.dot(g, d) > 0.0:  # back face (e.g. the inside of a garment): face the viewer
                n = -n
                g = -g
            p = origin + q.t * d
            if s == first:
                pc = rot @ (p - origin)
                m = face_mesh[f]
                out_depth[row, col] = pc[2]
                out_normal[row, col] = rot @ n
                label = mesh_label[m]
                if label_w[m] > 0:
                    uv = _uv(f, q.u, q.v, uvs, uv_faces)
                    label = _sample_label(label_texels, label_offset[m], label_w[m], label_h[m], uv)
                out_label[row, col] = label
                out_mesh[row, col] = m
                out_face[row, col] = f - mesh_first_face[m]
            if s >= 0:
                albedo = _albedo(f, q.u, q.v, faces, colors, uvs, uv_faces, face_mesh, tex_offset, tex_w, tex_h, texels)
                lambert = wp.max(wp.dot(n, light_dir), 0.0)
                visible = float(1.0)
                # Shadow rays leave along the triangle's normal: leaving along the interpolated one,
                # rays that graze a crumpled surface hit the neighbouring triangles (speckled
                # shadows). A triangle turned away from the light while its interpolated normal
                # is not (the shadow terminator) is left to the smooth Lambert fall-off.
                if shadow_samples > 0 and lambert > 0.0 and wp.dot(g, light_dir) > 0.0:
                    lit = int(0)
                    start = p + _SHADOW_EPS * g
                    for _k in range(shadow_samples):
                        a = 2.0 * wp.pi * wp.randf(rng)
                        r = spread * wp.sqrt(wp.randf(rng))
                        ld = wp.normalize(light_dir + r * (wp.cos(a) * lx + wp.sin(a) * ly))
                        if not wp.mesh_query_ray_anyhit(mesh, start, ld, 1.0e6):
                            lit += 1
                    visible = float(lit) / float(shadow_samples)
                color = albedo * (ambient + light * lambert * visible)
        if s == first and not q.result:
            out_depth[row, col] = 0.0
            out_normal[row, col] = wp.vec3(0.0, 0.0, 0.0)
            out_label[row, col] = 0
            out_mesh[row, col] = -1
            out_face[row, col] = -1
        if s >= 0:
            total += color
    mean = total / float(count)
    out_rgb[row, col] = wp.vec3(
        wp.pow(wp.clamp(mean[0], 0.0, 1.0), _INV_GAMMA),
        wp.pow(wp.clamp(mean[1], 0.0, 1.0), _INV_GAMMA),
        wp.pow(wp.clamp(mean[2], 0.0, 1.0), _INV_GAMMA),
    )


@wp.kernel(enable_backward=False)
def _accumulate_normals(
    points: wp.array(dtype=wp.vec3), faces: wp.array(dtype=wp.int32), normals: wp.array(dtype=wp.vec3)
):
    f = wp.tid()
    i = faces[3 * f]
    j = faces[3 * f + 1]
    k = faces[3 * f + 2]
    n = wp.cross(points[j] - points[i], points[k] - points[i])  # length = twice the area: area weighting
    wp.atomic_add(normals, i, n)
    wp.atomic_add(normals, j, n)
    wp.atomic_add(normals, k, n)


@wp.kernel(enable_backward=False)
def _normalize(normals: wp.array(dtype=wp.vec3)):
    v = wp.tid()
    n = normals[v]
    length = wp.length(n)
    if length > 1.0e-20:
        normals[v] = n / length


def _shading_normals(verts: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """[V, 3] float32 area-weighted unit vertex normals (verts [V, 3] float32, faces [F, 3] int), on
    the device of ``verts``; vertices in no triangle get zero.

    The shading normals of the caster, recomputed at every refit on its device. The package's
    :func:`~monocloth_warp.avatar.posing.vertex_normals` (torch, batched, differentiable) sums the
    face normals in another order and differs in the last bit, which would change every synthetic
    subject rendered so far; hence this private twin.
    """
    points = verts.to(torch.float32).contiguous()
    flat = faces.to(device=points.device, dtype=torch.int32).reshape(-1).contiguous()
    normals = torch.zeros_like(points)
    launch_tensors(_accumulate_normals, flat.numel() // 3, [points, flat, normals], points.device)
    launch_tensors(_normalize, points.shape[0], [normals], points.device)
    return normals


def _srgb_to_linear(c: torch.Tensor) -> torch.Tensor:
    return c.clamp(0.0, 1.0) ** _GAMMA


def _pack(images: Sequence[torch.Tensor | None], empty: torch.Tensor):
    """The meshes' images (``[H, W]`` or ``[H, W, C]``, or None) in one flat array (``empty`` if there are
    none), and per mesh the offset, width and height of its image in it (width 0: no image)."""
    flat, offsets, widths, heights = [], [], [], []
    start = 0
    for image in images:
        offsets.append(start if image is not None else 0)
        widths.append(0 if image is None else image.shape[1])
        heights.append(0 if image is None else image.shape[0])
        if image is not None:
            flat.append(image.reshape(image.shape[0] * image.shape[1], *image.shape[2:]))
            start += flat[-1].shape[0]
    return (torch.cat(flat) if flat else empty), offsets, widths, heights


class RayCaster:
    """Renders a fixed set of meshes whose vertices move from call to call (one BVH, refitted).

    Args:
        meshes: the meshes' topology and appearance (:class:`RenderMesh`).
        device: where to render (``cpu`` or ``cuda[:i]``); inputs are moved there.
    """

    def __init__(self, meshes: Sequence[RenderMesh], device: torch.device | str = "cpu") -> None:
        if not meshes:
            raise ValueError("meshes: expected at least one RenderMesh")
        self.device = torch.device(device)
        dev = self.device
        faces, uvs, uv_faces, colors, textures, label_textures = [], [], [], [], [], []
        self.num_verts: list[int] = []
        face_mesh, first_face, labels = [], [], []
        v_off = uv_off = f_off = 0
        for i, m in enumerate(meshes):
            f = torch.as_tensor(m.faces, dtype=torch.int64)
            if f.dim() != 2 or f.shape[1] != 3 or f.shape[0] == 0:
                raise ValueError(f"meshes[{i}].faces: expected [F, 3] with F > 0, got {list(f.shape)}")
            nv = int(f.max()) + 1 if m.num_verts is None else int(m.num_verts)
            if int(f.min()) < 0 or int(f.max()) >= nv:
                raise ValueError(f"meshes[{i}].faces: expected vertex indices in [0, {nv})")
            if m.vertex_colors is not None:
                vc = torch.as_tensor(m.vertex_colors, dtype=torch.float32)
                if vc.shape != (nv, 3):
                    raise ValueError(
                        f"meshes[{i}].vertex_colors: expected [{nv}, 3] (one per vertex), got {list(vc.shape)}"
                    )
                colors.append(_srgb_to_linear(vc))
            else:
                colors.append(torch.ones(nv, 3))
            if not 0 <= int(m.label) < 256:
                raise ValueError(f"meshes[{i}].label: expected a value in [0, 255], got {m.label}")
            self.num_verts.append(nv)
            faces.append(f + v_off)
            face_mesh.append(torch.full((f.shape[0],), i, dtype=torch.int32))
            first_face.append(f_off)
            labels.append(int(m.label))
            tex = None if m.texture is None else torch.as_tensor(m.texture, dtype=torch.float32)
            if tex is not None and (tex.dim() != 3 or tex.shape[2] != 3 or m.uvs is None):
                raise ValueError(f"meshes[{i}]: a texture must be [Ht, Wt, 3] and come with uvs")
            lab = None if m.label_texture is None else torch.as_tensor(m.label_texture)
            if lab is not None and (lab.dim() != 2 or lab.is_floating_point() or m.uvs is None):
                raise ValueError(f"meshes[{i}]: a label texture must be [Hl, Wl] integers and come with uvs")
            if lab is not None and (int(lab.min()) < 0 or int(lab.max()) > 255):
                raise ValueError(f"meshes[{i}].label_texture: expected labels in [0, 255]")
            textures.append(None if tex is None else _srgb_to_linear(tex))
            label_textures.append(None if lab is None else lab.to(torch.int32))
            if tex is not None or lab is not None:
                uv = torch.as_tensor(m.uvs, dtype=torch.float32)
                uvf = torch.as_tensor(m.faces if m.uv_faces is None else m.uv_faces, dtype=torch.int64)
                if uv.dim() != 2 or uv.shape[1] != 2 or uvf.shape != f.shape or int(uvf.max()) >= uv.shape[0]:
                    raise ValueError(f"meshes[{i}]: uvs must be [T, 2] and uv_faces [F, 3] indexing them")
                uvs.append(uv)
                uv_faces.append(uvf + uv_off)
                uv_off += uv.shape[0]
            else:
                uv_faces.append(torch.zeros_like(f))
            v_off += nv
            f_off += f.shape[0]
        self.faces = torch.cat(faces).to(dev)
        self._faces32 = self.faces.to(torch.int32).reshape(-1).contiguous()
        self._uvs = (torch.cat(uvs) if uvs else torch.zeros(1, 2)).to(dev).contiguous()
        self._uv_faces = torch.cat(uv_faces).to(torch.int32).reshape(-1).to(dev).contiguous()
        self._colors = torch.cat(colors).to(dev).contiguous()
        texels, tex_offset, tex_w, tex_h = _pack(textures, torch.zeros(1, 3))
        label_texels, label_offset, label_w, label_h = _pack(label_textures, torch.zeros(1, dtype=torch.int32))
        self._texels, self._label_texels = texels.to(dev).contiguous(), label_texels.to(dev).contiguous()
        self._face_mesh = torch.cat(face_mesh).to(dev)
        ints = {"first_face": first_face, "labels": labels, "tex_offset": tex_offset, "tex_w": tex_w, "tex_h": tex_h,
                "label_offset": label_offset, "label_w": label_w, "label_h": label_h}  # fmt: skip
        self._ints = {k: torch.tensor(v, dtype=torch.int32, device=dev) for k, v in ints.items()}
        self._points = torch.zeros(v_off, 3, device=dev)
        self._mesh: wp.Mesh | None = None

    def set_vertices(self, verts: Sequence[torch.Tensor]) -> None:
        """Move the meshes: ``verts[i]`` is [V_i, 3] world positions of mesh ``i`` (metres)."""
        if len(verts) != len(self.num_verts):
            raise ValueError(f"verts: expected {len(self.num_verts)} vertex arrays (one per mesh), got {len(verts)}")
        start = 0
        for i, (v, nv) in enumerate(zip(verts, self.num_verts, strict=True)):
            v = torch.as_tensor(v)
            if v.shape != (nv, 3):
                raise ValueError(f"verts[{i}]: expected [{nv}, 3], got {list(v.shape)}")
            self._points[start : start + nv].copy_(v)
            start += nv
        if not bool(torch.isfinite(self._points.sum())):  # one reduction: NaN and inf propagate
            raise ValueError("verts: NaN or infinite positions")
        self._normals = _shading_normals(self._points, self._faces32)
        with warp_scope(self.device):
            if self._mesh is None:
                self._mesh = wp.Mesh(
                    points=wp.from_torch(self._points, dtype=wp.vec3), indices=wp.from_torch(self._faces32)
                )
            else:
                self._mesh.refit()

    def render(
        self, K: torch.Tensor, viewmat: torch.Tensor, width: int, height: int, shading: Shading = Shading()
    ) -> RayCastOutput:
        """Render the meshes at their current positions (see :meth:`set_vertices`) from one camera.

        Args:
            K: [3, 3] intrinsics; viewmat: [4, 4] world→camera (OpenCV); width, height: image size.
        """
        if self._mesh is None:
            raise RuntimeError("render: call set_vertices first")
        K = torch.as_tensor(K, dtype=torch.float64).cpu()
        viewmat = torch.as_tensor(viewmat, dtype=torch.float64).cpu()
        if K.shape != (3, 3) or viewmat.shape != (4, 4):
            raise ValueError(f"K, viewmat: expected [3, 3] and [4, 4], got {list(K.shape)}, {list(viewmat.shape)}")
        rot = viewmat[:3, :3]
        centre = -(rot.T @ viewmat[:3, 3])
        light = np.asarray(shading.light_dir, np.float64)
        light = light / np.linalg.norm(light)
        dev = self.device
        rgb = torch.empty(height, width, 3, device=dev)
        depth = torch.empty(height, width, device=dev)
        normals = torch.empty(height, width, 3, device=dev)
        labels = torch.empty(height, width, dtype=torch.int32, device=dev)
        mesh = torch.empty(height, width, dtype=torch.int32, device=dev)
        face = torch.empty(height, width, dtype=torch.int32, device=dev)
        bg = _srgb_to_linear(torch.tensor(shading.background, dtype=torch.float32)).tolist()
        launch_tensors(
            _render,
            (height, width),
            [
                self._mesh.id,
                self._faces32,
                self._normals,
                self._colors,
                self._uvs,
                self._uv_faces,
                self._face_mesh,
                self._ints["labels"],
                self._ints["first_face"],
                self._ints["tex_offset"],
                self._ints["tex_w"],
                self._ints["tex_h"],
                self._texels,
                self._ints["label_offset"],
                self._ints["label_w"],
                self._ints["label_h"],
                self._label_texels,
                wp.mat33(*rot.reshape(-1).tolist()),
                wp.vec3(*centre.tolist()),
                wp.vec4(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])),
                float(K[0, 1]),
                wp.vec3(*light.tolist()),
                float(shading.light),
                float(shading.ambient),
                wp.vec3(*bg),
                int(shading.shadow_samples),
                float(np.radians(shading.light_radius_deg)),
                int(shading.supersample),
                int(shading.seed),
                rgb,
                depth,
                normals,
                labels,
                mesh,
                face,
            ],
            dev,
        )
        return RayCastOutput(
            rgb=rgb,
            mask=mesh >= 0,
            labels=labels.to(torch.uint8),
            depth=depth,
            normals=normals,
            mesh=mesh,
            face=face,
        )
