"""What the avatar needs from a body model, in one small structure.

An :class:`AvatarTemplate` is the (upsampled) canonical body mesh with its skinning, part labels,
mesh graph and the influence of CloSim's pose-feature joints on every vertex. Any body backend can
produce one (:func:`template_from_body`), and it is all the avatar stores of the body, so an avatar
file stays usable without the body model's assets.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch

PARTS = ("body", "face", "left_hand", "right_hand")


@dataclass(frozen=True)
class AvatarTemplate:
    """Canonical template of the avatar (project frame: y up, facing +z, metres).

    Attributes:
        verts: ``[N, 3]`` float32 canonical vertex positions (one Gaussian per vertex).
        faces: ``[F, 3]`` int64 triangles.
        skin_indices: ``[N, K]`` int64 bone of each skinning weight.
        skin_weights: ``[N, K]`` float32 weights (rows sum to 1).
        parts: ``[N]`` int64 index into :data:`PARTS`.
        edges: ``[E, 2]`` int64 undirected mesh edges (the GCN graph).
        feature_influence: ``[N, P]`` float32 influence of each pose-feature joint on each vertex.
    """

    verts: torch.Tensor
    faces: torch.Tensor
    skin_indices: torch.Tensor
    skin_weights: torch.Tensor
    parts: torch.Tensor
    edges: torch.Tensor
    feature_influence: torch.Tensor

    def __post_init__(self) -> None:
        n = self.verts.shape[0]
        expect = {
            "verts": (n, 3),
            "skin_weights": (n, self.skin_indices.shape[1]),
            "skin_indices": (n, self.skin_weights.shape[1]),
            "parts": (n,),
            "feature_influence": (n, self.feature_influence.shape[1]),
        }
        for name, shape in expect.items():
            if tuple(getattr(self, name).shape) != shape:
                raise ValueError(
                    f"AvatarTemplate.{name}: expected shape {list(shape)}, got {list(getattr(self, name).shape)}"
                )
        for name in ("faces", "edges"):
            t = getattr(self, name)
            if t.dim() != 2 or t.shape[1] != (3 if name == "faces" else 2):
                raise ValueError(
                    f"AvatarTemplate.{name}: expected [*, {3 if name == 'faces' else 2}], got {list(t.shape)}"
                )

    @property
    def num_verts(self) -> int:
        return self.verts.shape[0]

    def part_mask(self, part: str) -> torch.Tensor:
        if part not in PARTS:
            raise ValueError(f"part: expected one of {PARTS}, got {part!r}")
        return self.parts == PARTS.index(part)

    def to(self, device: torch.device | str) -> AvatarTemplate:
        return AvatarTemplate(**{f.name: getattr(self, f.name).to(device) for f in fields(self)})

    def state(self) -> dict[str, torch.Tensor]:
        return {f.name: getattr(self, f.name).cpu() for f in fields(self)}

    @classmethod
    def from_state(cls, state: dict[str, torch.Tensor]) -> AvatarTemplate:
        missing = [f.name for f in fields(cls) if f.name not in state]
        if missing:
            raise ValueError(f"avatar template: missing fields {missing}")
        return cls(**{f.name: state[f.name] for f in fields(cls)})


def feature_influence(body, skin_indices: torch.Tensor, skin_weights: torch.Tensor) -> torch.Tensor:
    """``[N, 21]`` influence of each pose-feature joint on each vertex, from its skinning weights.

    Every bone is assigned to the nearest pose-feature joint at or above it in the hierarchy (by drive
    bone); a vertex's influence of a joint is the summed weight of its bones assigned to it. Bones above
    every feature joint (the pelvis) count for none.
    """
    names = body.pose_feature_joints
    drive = {body.data.bone(name, "drive"): p for p, name in enumerate(names)}
    owner = []
    for bone in range(body.num_joints):
        b = bone
        while b >= 0 and b not in drive:
            b = body.parents[b]
        owner.append(drive.get(b, -1))
    owner = torch.tensor(owner, dtype=torch.int64)
    assigned = owner[skin_indices.cpu()]  # [N, K]
    influence = torch.zeros(skin_indices.shape[0], len(names) + 1)
    influence.scatter_add_(1, torch.where(assigned >= 0, assigned, len(names)), skin_weights.cpu().float())
    return influence[:, : len(names)]


def template_from_body(body, *, upsampled: bool = True) -> AvatarTemplate:
    """The avatar template of a :class:`~monocloth_warp.body.BodyModel` (its upsampled mesh by default)."""
    tpl = body.upsampled if upsampled else body.template
    return AvatarTemplate(
        verts=tpl.verts.detach().float().cpu(),
        faces=tpl.faces.cpu(),
        skin_indices=tpl.skin_indices.cpu(),
        skin_weights=tpl.skin_weights.detach().float().cpu(),
        parts=tpl.part_labels.cpu(),
        edges=tpl.edges.cpu(),
        feature_influence=feature_influence(body, tpl.skin_indices, tpl.skin_weights),
    )
