"""CloSim, the cloth simulation module of MonoCloth: a GCN over the garment's mesh graph, a GRU over a
window of poses, and an MLP that predicts per-frame offsets of the cloth Gaussians.

For cloth Gaussian ``n`` and frame ``t`` of a pose window (the paper's Eq. for ``Z_t`` and ``Ψ``)::

    Z_t[n]            = GCN([feat_cano[n] ‖ feat_pose_t[n]], E_cloth)          d = 128
    H[n, 1..T]        = GRU(Z_1[n], …, Z_T[n]; h0[n])
    Δx_t, Δc_t, Δs_t  = Ψ(H[n, t])                                              3 + 3 + 1

``feat_cano`` (N×96) is sampled from the avatar's triplane; ``feat_pose_t`` (N×126) is the pose of 21
body joints as 6D rotations (21 × 6), each joint's block scaled by how strongly the joint drives the
Gaussian (its skinning influence) so that the pose feature is local — a sleeve hears the elbow, a hem
hears the knees — rather than one global vector that the GCN could not tell apart across nodes.

The GRU's hidden state is returned, so animation can carry it across consecutive windows.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import torch
from torch import nn

from monocloth_warp.body.kinematics import rotation_6d
from monocloth_warp.kernels import GraphConv

CANONICAL_FEATURES = 96
POSE_FEATURES = 126  # 21 joints × 6D rotation
OFFSET_CHANNELS = 7  # Δx (3), Δc (3), Δs (1)


@dataclass(frozen=True)
class CloSimConfig:
    """Sizes of CloSim (the paper's values are the defaults)."""

    hidden: int = 128
    gcn_layers: int = 2
    mlp_hidden: int = 128
    # Offsets start at zero and grow as training needs them; the last layer is scaled by this.
    init_scale: float = 1e-3


def pose_features(joint_6d: torch.Tensor, influence: torch.Tensor) -> torch.Tensor:
    """Per-Gaussian pose features ``[T, N, 6·P]`` from joint rotations and per-Gaussian joint influence.

    Args:
        joint_6d: ``[T, P, 6]`` 6D rotations of the pose-feature joints (P = 21 for 126-d), as
            :meth:`monocloth_warp.body.BodyModel.pose_feature` returns them (reshaped).
        influence: ``[N, P]`` non-negative influence of each joint on each Gaussian (rows sum to ≤ 1).
    """
    # The rest pose has identity rotations; subtract their 6D vector so it gives zero features.
    rest = rotation_6d(torch.eye(3, dtype=joint_6d.dtype, device=joint_6d.device))
    six = joint_6d - rest
    return (influence[None, :, :, None] * six[:, None]).reshape(six.shape[0], influence.shape[0], -1)


class CloSim(nn.Module):
    """GCN → GRU → MLP over the cloth Gaussians of one garment graph.

    Shapes: ``feat_cano [N, 96]``, ``feat_pose [T, N, 126]``, ``edges [E, 2]`` (indices into the N cloth
    Gaussians) → offsets ``[T, N, 7]`` and the final hidden state ``[N, hidden]``.
    """

    def __init__(self, config: CloSimConfig = CloSimConfig()) -> None:
        super().__init__()
        self.config = config
        widths = [CANONICAL_FEATURES + POSE_FEATURES] + [config.hidden] * config.gcn_layers
        self.gcn = nn.ModuleList(GraphConv(a, b) for a, b in itertools.pairwise(widths))
        self.gru = nn.GRU(config.hidden, config.hidden, batch_first=True)
        self.mlp = nn.Sequential(
            nn.Linear(config.hidden, config.mlp_hidden),
            nn.ReLU(),
            nn.Linear(config.mlp_hidden, OFFSET_CHANNELS),
        )
        with torch.no_grad():
            self.mlp[-1].weight.mul_(config.init_scale)
            self.mlp[-1].bias.zero_()

    def forward(
        self,
        feat_cano: torch.Tensor,
        feat_pose: torch.Tensor,
        edges: torch.Tensor,
        hidden: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        num_frames, num_nodes = feat_pose.shape[:2]
        if feat_cano.shape != (num_nodes, CANONICAL_FEATURES):
            raise ValueError(
                f"feat_cano: expected shape [{num_nodes}, {CANONICAL_FEATURES}], got {list(feat_cano.shape)}"
            )
        if feat_pose.dim() != 3 or feat_pose.shape[2] != POSE_FEATURES:
            raise ValueError(f"feat_pose: expected shape [T, N, {POSE_FEATURES}], got {list(feat_pose.shape)}")
        if num_nodes == 0:
            empty = feat_pose.new_zeros((num_frames, 0, OFFSET_CHANNELS))
            return empty, feat_pose.new_zeros((0, self.config.hidden))
        z = torch.cat([feat_cano.expand(num_frames, -1, -1), feat_pose], dim=-1)  # [T, N, 222]
        for i, layer in enumerate(self.gcn):
            z = layer(z, edges, check_values=False)
            if i < len(self.gcn) - 1:
                z = torch.relu(z)
        h0 = None if hidden is None else hidden[None]
        out, h_last = self.gru(z.transpose(0, 1), h0)  # [N, T, hidden]
        offsets = self.mlp(out).transpose(0, 1)  # [T, N, 7]
        return offsets, h_last[0]


def interpolate_offsets(offsets: torch.Tensor, alpha: torch.Tensor | float) -> torch.Tensor:
    """The paper's sampling strategy: offsets at a random time inside the window ``[T−Δt, T+Δt]``.

    ``Δ̂_t = (1 − α) Δ_{T−Δt} + α Δ_{T+Δt}`` with ``α ∈ [0, 1]`` the normalised position of ``t`` in the
    window; ``offsets`` is ``[3, N, C]`` (frames T−Δt, T, T+Δt). Returns ``[N, C]``.
    """
    return torch.lerp(offsets[0], offsets[-1], torch.as_tensor(alpha, dtype=offsets.dtype, device=offsets.device))


def split_offsets(offsets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``[..., 7]`` → ``(Δx [..., 3], Δc [..., 3], Δs [..., 1])``."""
    return offsets[..., :3], offsets[..., 3:6], offsets[..., 6:]
