"""Driving many frames of one pose sequence at once, each exactly as :func:`~.drive.drive_frame` drives it.

Frame ``t`` gets CloSim's window ``[t−Δ, t, t+Δ]`` (clamped) from a zero state, its offsets at the
frame's place ``α`` in the window, and the pose-dependent body offsets of its pose: what training,
evaluation and the viewer's timeline ask for. Driven one frame at a time, most of that work is done
again for every frame although it depends on the avatar alone, or on one pose of the sequence:

* CloSim's first graph convolution is linear in its input ``[feat_cano ‖ feat_pose_t]``, and
  ``feat_pose_t = influence ⊗ six_t`` (:func:`~.closim.pose_features`), so
  ``Â X_t W = Â feat_cano W_c + (Â influence) M_t`` with ``M_t [P, hidden]`` the pose's 6D rotations
  contracted with ``W_p``: ``Â feat_cano W_c`` and ``Â influence`` are the avatar's, ``M_t`` is a few
  thousand multiply-adds. The body MLP's first layer splits the same way.
* The GCN's output and the GRU's input projection of pose ``u`` are the same in every window that
  holds ``u`` (three of them: as ``T−Δt``, ``T`` and ``T+Δt``): computed once per pose and kept for the
  windows that follow (:attr:`SequenceDriver.keep` poses).
* From a zero state the GRU's first step needs no hidden projection.

What is left per frame is the GRU's two hidden projections, CloSim's MLP at the window's two ends and
the skinning. CloSims that read the root's motion (``root_motion``, ``motion_basis``) see it relative
to each window's centre frame, so their inputs differ from window to window: they run window by
window, as :func:`~.drive.drive_frame` runs them (only the body offsets are shared).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch.nn import functional as F

from monocloth_warp.avatar.closim import from_rest, interpolate_offsets, root_motion_features

from .drive import check_sequence, joint_features, window_indices, window_position
from .model import GaussianAvatar
from .render import PosedGaussians


@dataclass
class FrameOffsets:
    """What one frame adds to the canonical avatar, as :func:`~.drive.drive_frame` computes it."""

    frame: int
    cloth: torch.Tensor | None  # [Nc, 7] CloSim's offsets at the frame's α, or None without CloSim
    body: torch.Tensor  # [N, 3] pose-dependent body offsets (zero on the cloth set)
    bone_transforms: torch.Tensor  # [1, J, 4, 4] canonical → posed


def _bias(layer) -> torch.Tensor | float:
    return 0.0 if layer.bias is None else layer.bias


def _sparse(dense: torch.Tensor) -> torch.Tensor:
    """``dense [R, C]`` as a CSR matrix: a Gaussian hears one or two of the 21 pose joints, and a
    product with the CSR form of its influence is twice as fast."""
    with warnings.catch_warnings():  # torch calls its CSR layout beta; matrix products with it are not
        warnings.filterwarnings("ignore", "Sparse CSR tensor support is in beta", UserWarning)
        return dense.to_sparse_csr()


def _normalised_adjacency(edges: torch.Tensor, num_nodes: int, like: torch.Tensor) -> torch.Tensor:
    """:func:`~monocloth_warp.kernels.gcn_aggregate`'s ``Â = D^-1/2 (A + I) D^-1/2`` as a sparse CSR
    matrix ``[N, N]`` (dtype and device of ``like``): one product with it is a fifth of the kernel's time
    on the CPU, and the matrix is the avatar's (``tests/avatar/test_drive_frames.py`` compares the two)."""
    src, dst = edges[:, 0].long(), edges[:, 1].long()
    ones = like.new_ones(edges.shape[0])
    degree = like.new_ones(num_nodes).index_add(0, src, ones).index_add(0, dst, ones)
    inv_sqrt = degree.rsqrt()
    coef = inv_sqrt[src] * inv_sqrt[dst]
    diagonal = torch.arange(num_nodes, device=edges.device)
    index = torch.stack([torch.cat([src, dst, diagonal]), torch.cat([dst, src, diagonal])])
    values = torch.cat([coef, coef, 1.0 / degree])
    return _sparse(torch.sparse_coo_tensor(index, values, (num_nodes, num_nodes), check_invariants=True).coalesce())


class SequenceDriver:
    """The avatar driven at any frames of one pose sequence (module docstring).

    Args:
        avatar: the avatar (its device). body: the body model it was fitted with, same device.
        poses: ``[T, J, 3, 3]`` the sequence's rotations; transl: ``[T, 3]`` metres.
        half_width: CloSim's window half-width Δ in frames (:func:`~.drive.window_half_width`).
        use_closim, use_body_offsets: as for :func:`~.drive.drive_frame`.
        keep: how many poses' GRU inputs are kept for the windows that follow (each ``3 × [Nc, hidden]``
            float32, 13 MB for 8,460 cloth Gaussians); default ``2Δ + 1``, what frames asked for in
            order need (a pose is in the windows of the frames ``Δ`` before it to ``Δ`` after it).

    Nothing here records gradients: it is for showing and rendering frames. The avatar's weights are
    read when the driver is made (a changed avatar needs a new driver: the viewer makes one per snapshot).
    """

    def __init__(
        self,
        avatar: GaussianAvatar,
        body,
        poses: torch.Tensor,
        transl: torch.Tensor,
        half_width: int,
        *,
        use_closim: bool = True,
        use_body_offsets: bool = True,
        keep: int | None = None,
    ) -> None:
        check_sequence(body, poses, transl)
        self.avatar, self.body, self.poses, self.transl = avatar, body, poses, transl
        self.half_width = half_width
        self.keep = 2 * half_width + 1 if keep is None else keep
        self.num_frames = poses.shape[0]
        self.use_closim = use_closim and bool(avatar.cloth.any())
        self.use_body_offsets = use_body_offsets and avatar.config.body_offsets
        self._inputs: dict[int, tuple[torch.Tensor, ...]] = {}  # pose → the GRU's input projections
        with torch.no_grad():
            self.features = avatar.canonical_features()
            self._six = joint_features(body, poses)  # [T, P, 6]
            self._prepare_body()
            self.windowed = self.use_closim and avatar.closim.config.reads_root
            if self.use_closim and not self.windowed:
                self._prepare_closim()

    # ----- what depends on the avatar only ------------------------------------------------------------

    def _prepare_body(self) -> None:
        avatar, width = self.avatar, self.features.shape[1]
        self._body_rows = torch.nonzero(~avatar.cloth)[:, 0]
        if not self.use_body_offsets:
            return
        first = avatar.body_mlp[0]
        self._body_base = F.linear(self.features[self._body_rows], first.weight[:, :width], first.bias)  # [Nb, 64]
        self._body_influence = _sparse(avatar.t_feature_influence[self._body_rows])  # [Nb, P]
        self._body_weight = first.weight[:, width:].reshape(first.out_features, -1, 6)  # [64, P, 6]
        self._body_rest = avatar.body_mlp[1:]  # the MLP after its first layer

    def _prepare_closim(self) -> None:
        avatar, closim = self.avatar, self.avatar.closim
        index, edges = avatar.cloth_index, avatar.cloth_edges
        first, last, width = closim.gcn[0], closim.gcn[-1], self.features.shape[1]
        influence = avatar.t_feature_influence[index]  # [Nc, P]
        self._adjacency = _normalised_adjacency(edges, index.numel(), self.features)
        # The first layer (any GraphConv is Â X W + b, whichever order it multiplies in) split in two.
        base = self._adjacency @ (self.features[index] @ first.weight[:width])
        self._gcn_base = base + _bias(first)
        self._gcn_influence = _sparse(self._adjacency @ influence)  # [Nc, P]
        self._gcn_weight = first.weight[width:].reshape(influence.shape[1], 6, -1)  # [P, 6, hidden]
        # The GRU's gates r, z, n (torch.nn.GRU's order) one tensor each: elementwise work on a third of
        # a row is twice as slow as on a tensor of its own. The last GraphConv's weight and bias are
        # folded into the input projections, and the hidden biases of r and z into theirs.
        gru, hidden = closim.gru, closim.config.hidden
        w_ih, w_hh = gru.weight_ih_l0.split(hidden), gru.weight_hh_l0.split(hidden)
        b_ih, b_hh = gru.bias_ih_l0.split(hidden), gru.bias_hh_l0.split(hidden)
        folded = len(closim.gcn) > 1
        self._w_in = [(last.weight @ w.t() if folded else w.t()).contiguous() for w in w_ih]
        carried = folded and last.bias is not None
        self._b_in = [b + last.bias @ w.t() if carried else b.clone() for w, b in zip(w_ih, b_ih, strict=True)]
        self._b_in[0], self._b_in[1] = self._b_in[0] + b_hh[0], self._b_in[1] + b_hh[1]
        self._w_hh = [w.t() for w in w_hh]
        self._b_hn = b_hh[2]

    # ----- per pose -----------------------------------------------------------------------------------

    def _gru_inputs(self, poses: list[int], frame: int) -> list[tuple[torch.Tensor, ...]]:
        """The GRU's input projections of poses ``poses`` (the window of ``frame``), three ``[Nc, hidden]``
        each (gates r, z, n; the hidden biases of r and z added). Kept ones are reused; the kept poses
        farthest from ``frame`` go first, so that frames asked for in order compute each pose once."""
        missing = [u for u in dict.fromkeys(poses) if u not in self._inputs]
        adjacency, layers = self._adjacency, self.avatar.closim.gcn
        for u in missing:  # one pose at a time: the products stay the size that runs fastest
            m = torch.einsum("pk,pko->po", from_rest(self._six[u]), self._gcn_weight)  # [P, hidden]
            z = torch.addmm(self._gcn_base, self._gcn_influence, m)
            for layer in layers[1:-1]:
                z = adjacency @ torch.relu(z) @ layer.weight + _bias(layer)
            if len(layers) > 1:
                z = adjacency @ torch.relu(z)  # the last layer's aggregation (its weight is folded)
            self._inputs[u] = tuple(torch.addmm(b, z, w) for w, b in zip(self._w_in, self._b_in, strict=True))
        window = [self._inputs[u] for u in poses]
        for u in sorted(self._inputs, key=lambda u: abs(u - frame))[self.keep :]:
            del self._inputs[u]
        return window

    def _gru_step(self, gi: tuple[torch.Tensor, ...], h: torch.Tensor | None) -> torch.Tensor:
        """One step of ``torch.nn.GRU`` from the input projections ``gi`` (:meth:`_gru_inputs`) and the
        state ``h [Nc, hidden]`` (None: zero)."""
        i_r, i_z, i_n = gi
        if h is None:
            r, z = torch.sigmoid(i_r), torch.sigmoid(i_z)
            n = torch.addcmul(i_n, r, self._b_hn).tanh_()
            return torch.addcmul(n, z, n, value=-1.0)  # (1 − z) n
        w_r, w_z, w_n = self._w_hh
        r = torch.addmm(i_r, h, w_r).sigmoid_()
        z = torch.addmm(i_z, h, w_z).sigmoid_()
        n = torch.addcmul(i_n, r, torch.addmm(self._b_hn, h, w_n)).tanh_()
        return torch.lerp(n, h, z)  # (1 − z) n + z h

    def _cloth_offsets(self, t: int) -> torch.Tensor:
        """``[Nc, 7]`` CloSim's offsets of frame ``t`` (its window from a zero state, at its α)."""
        window = window_indices(t, self.half_width, self.num_frames)
        alpha = window_position(window, t)
        avatar = self.avatar
        if self.windowed:
            root = root_motion_features(self.poses[window, 0], self.transl[window].to(self.poses.dtype), centre=1)
            offsets, _ = avatar.cloth_offsets(self._six[window], self.features, None, root)
            return interpolate_offsets(offsets, alpha)
        first, middle, last = self._gru_inputs(window, t)
        h1 = self._gru_step(first, None)
        h3 = self._gru_step(last, self._gru_step(middle, h1))
        mlp = avatar.closim.mlp
        return interpolate_offsets(torch.stack([mlp(h1), mlp(h3)]), alpha)  # the window's first and last frames

    def _body_offsets(self, t: int) -> torch.Tensor:
        """``[N, 3]`` the pose-dependent offsets of the non-cloth Gaussians in frame ``t``."""
        avatar = self.avatar
        out = self.features.new_zeros((avatar.num_gaussians, 3))
        if self.use_body_offsets and self._body_rows.numel():
            m = torch.einsum("pk,opk->po", from_rest(self._six[t]), self._body_weight)  # [P, 64]
            hidden = torch.addmm(self._body_base, self._body_influence, m)
            out[self._body_rows] = self._body_rest(hidden)
        return out

    # ----- frames -------------------------------------------------------------------------------------

    @torch.no_grad()
    def offsets(self, frames: Sequence[int]) -> list[FrameOffsets]:
        """The :class:`FrameOffsets` of ``frames`` (indices into the sequence), in that order; consecutive
        frames share the most work."""
        frames = [int(t) for t in frames]
        if any(not 0 <= t < self.num_frames for t in frames):
            raise ValueError(f"frames: expected indices in [0, {self.num_frames}), got {frames}")
        if not frames:
            return []
        bone_transforms, _ = self.body.forward(self.poses[frames], transl=self.transl[frames], check_values=False)
        return [
            FrameOffsets(
                t,
                self._cloth_offsets(t) if self.use_closim else None,
                self._body_offsets(t),
                bone_transforms[i : i + 1],
            )
            for i, t in enumerate(frames)
        ]

    @torch.no_grad()
    def gaussians(self, t: int, garment: torch.Tensor | None = None) -> PosedGaussians:
        """Frame ``t`` posed: :func:`~.drive.drive_frame`'s ``gaussians`` (``garment [Vg, 3]`` as there)."""
        (frame,) = self.offsets([t])
        return self.avatar.posed(frame.bone_transforms, frame.cloth, frame.body, None, garment)
