"""``wp.Mesh`` BVHs over moving triangle meshes, cached per faces tensor (for the ops that query one).

Body collision (:mod:`.cloth_collision`: closest points and winding numbers) and light visibility
(:mod:`.visibility`: ray casts) both query a mesh whose triangles are fixed over a run while its
vertices move every step. :func:`cached_meshes` keeps one :class:`CachedMeshes` per faces tensor,
device, batch and vertex count, and rebuilds its BVHs when the vertices change.
"""

from __future__ import annotations

import ctypes
import weakref

import torch
import warp as wp

from ._index_plans import PLANS
from .bridge import warp_scope


class CachedMeshes:
    """One ``wp.Mesh`` per batch element over a float32 copy of the positions, rebuilt (or refit) on update.

    By default the BVHs are rebuilt, not refit, whenever the positions change: a refit keeps the tree
    topology of the first positions it was built over, so the results of a query that picks one
    triangle (which wins a tie at a shared edge: closest points) would depend on the history of calls,
    and a resumed fit would not repeat a straight one bit for bit. A build costs about 22 ms against
    15 ms for a refit of Anny's 27k faces with winding-number support on the CPU. A query whose answer
    is the same whichever triangle the walk meets first (any hit along a ray) may take ``refit``: the
    refit bounds enclose the same triangles, so the answer does not depend on the topology, and without
    winding-number support a refit of those 27k faces takes 0.3 ms against an 8 ms build (the rays
    then cost within a few per cent of a fresh tree's over the default subject's motion). The points
    are a copy (never a view of the caller's tensor, which a later update overwrites).

    Args:
        faces32: ``[F, 3]`` int32 triangles, contiguous.
        verts: ``[B, V, 3]`` positions (any float dtype; copied to float32).
        winding_number: build the winding-number support (``wp.mesh_query_point_sign_winding_number``).
        refit: refit the BVHs on update instead of rebuilding them (for topology-independent queries only).
    """

    def __init__(self, faces32: torch.Tensor, verts: torch.Tensor, winding_number: bool, refit: bool = False) -> None:
        self.points = verts.detach().to(torch.float32, copy=True).contiguous()
        self.indices = faces32.reshape(-1).contiguous()
        self.faces32 = faces32
        self.winding_number = winding_number
        self.refit = refit
        self._build(verts.device)
        self._source: weakref.ref | None = None
        self._key: tuple[int, int] | None = None

    def _build(self, device: torch.device) -> None:
        with warp_scope(device):
            indices = wp.from_torch(self.indices, dtype=wp.int32)
            self.meshes = [
                wp.Mesh(
                    wp.from_torch(self.points[b], dtype=wp.vec3), indices, support_winding_number=self.winding_number
                )
                for b in range(self.points.shape[0])
            ]
        # the uint64 ids' bits as int64, the torch type Warp reads as uint64 (launch_tensors takes tensors)
        ids = [ctypes.c_int64(m.id).value for m in self.meshes]
        self.ids = torch.tensor(ids, dtype=torch.int64).to(device)

    def update(self, verts: torch.Tensor, source: torch.Tensor) -> None:
        """Rebuild over ``verts [B, V, 3]``, a view of the caller's ``source`` tensor.

        The same ``source`` passed again unchanged (same object, version and storage) keeps the BVHs.
        """
        key = (source.data_ptr(), source._version)
        if self._source is not None and self._source() is source and self._key == key:
            return
        if self._source is not None:  # the constructor built over these positions already
            self.points.copy_(verts.detach())
            if self.refit:
                with warp_scope(verts.device):
                    for mesh in self.meshes:  # the wp.Mesh objects view self.points
                        mesh.refit()
            else:
                self._build(verts.device)
        self._source, self._key = weakref.ref(source), key


def cached_meshes(
    faces: torch.Tensor, verts: torch.Tensor, source: torch.Tensor, *, winding_number: bool, refit: bool = False
) -> CachedMeshes:
    """The BVHs of ``faces [F, 3]`` (F ≥ 1, indices already range checked) over ``verts [B, V, 3]``, a
    view of the caller's ``source``; cached per faces tensor, device, shape, ``winding_number`` and
    ``refit`` (:class:`CachedMeshes`)."""
    batch, num_verts = verts.shape[:2]

    def build() -> CachedMeshes:
        return CachedMeshes(faces.to(torch.int32).contiguous(), verts, winding_number, refit)

    meshes = PLANS.get("meshes", faces, (str(verts.device), batch, num_verts, winding_number, refit), build)
    meshes.update(verts, source)
    return meshes
