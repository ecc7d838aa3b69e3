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
the skinning. The MLP's last layer is linear, so it runs once, on the lerp of its hidden layer at the
two ends. On the CPU the dense products go through oneDNN with the activation fused (:func:`_linear`),
and ``tanh`` is ``2σ(2x) − 1`` (:func:`_tanh_of_double_`): torch's own CPU ``tanh`` is several times
slower than its sigmoid. The bone transforms and joints of every frame come from one forward
kinematics of the sequence, without skinning the body's mesh.

CloSims that read the root's motion (``root_motion``, ``motion_basis``) see it relative to each
window's centre frame, so their inputs differ from window to window: they run window by window, as
:func:`~.drive.drive_frame` runs them (only the body offsets are shared).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch.nn import functional as F

from monocloth_warp.avatar.closim import from_rest, interpolate_offsets, root_motion_features
from monocloth_warp.kernels.graph import normalised_adjacency, sparse_csr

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


def _linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, activation: str = "none") -> torch.Tensor:
    """``activation(x @ weight.T + bias)`` for ``x [R, C]``, ``weight [O, C]``, ``bias [O]`` or None;
    ``activation`` is ``"none"``, ``"relu"`` or ``"sigmoid"``.

    float32 on the CPU with 32 outputs or more goes through oneDNN's matrix product with the activation
    fused (``torch.ops.mkldnn._linear_pointwise``, what ``torch.compile`` lowers CPU linear layers to):
    2–2.5× ``torch.addmm`` (MKL) on the project's AMD EPYC (Zen 5) CPU for ``[5,655, 128] × [128, 128]``, the
    shape of CloSim's products (docs/performance.md). Narrower products (the MLPs' last layers, 3 or 7
    outputs) and other devices take ``F.linear``, twice as fast there."""
    if x.device.type == "cpu" and x.dtype == torch.float32 and weight.shape[0] >= 32 and _ONEDNN:
        return torch.ops.mkldnn._linear_pointwise(x, weight, bias, activation, [], "")
    y = F.linear(x, weight, bias)
    return y if activation == "none" else getattr(torch, activation)(y)


def _onednn_works() -> bool:
    """Whether torch has the fused oneDNN product of :func:`_linear` and it computes what ``F.linear``
    does: the op is private to torch, so a release may drop it or change its arguments; then every
    product takes ``F.linear`` (slower, the same numbers to rounding)."""
    if not (torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_linear_pointwise")):
        return False
    try:
        x, w, b = torch.linspace(-1, 1, 64).reshape(2, 32), torch.linspace(-1, 1, 1024).reshape(32, 32), torch.ones(32)
        y = torch.ops.mkldnn._linear_pointwise(x, w, b, "relu", [], "")
        return bool(torch.allclose(y, F.linear(x, w, b).relu(), atol=1e-5))
    except (RuntimeError, TypeError):
        return False


_ONEDNN = _onednn_works()
_BLOCK_ROWS = 3000  # the most cloth Gaussians one block of CloSim's GRU and MLP takes (SequenceDriver)


def _tanh_of_double_(x: torch.Tensor) -> torch.Tensor:
    """``tanh(x / 2)`` in place, as ``2σ(x) − 1``: within 2e-7 of torch's ``tanh`` in float32 and a
    quarter of its time on the CPU. The GRU's n gate is computed doubled (its weights and biases times
    2, which changes no bit of the products) so that no pass halves it."""
    return x.sigmoid_().mul_(2.0).sub_(1.0)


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

    ``joints [T, J, 3]``: the posed joints of every frame (``body.joints``), from the same forward kinematics
    as the bone transforms.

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
        self._inputs: dict[int, tuple] = {}  # pose → the GRU's input projections, by block (_gru_inputs)
        with torch.no_grad():
            self.features = avatar.canonical_features()
            self._six = joint_features(body, poses)  # [T, P, 6]
            # body.forward's bone transforms, without its posed mesh; the joints [T, J, 3] with them.
            self._bone_transforms, self.joints = body.posed_bones(poses, transl=transl, check_values=False)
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
        # a Gaussian hears one or two of the 21 joints: a product with the CSR form is twice as fast
        self._body_influence = sparse_csr(avatar.t_feature_influence[self._body_rows])  # [Nb, P]
        self._body_weight = first.weight[:, width:].reshape(first.out_features, -1, 6)  # [64, P, 6]
        last = avatar.body_mlp[-1]  # Linear, ReLU, Linear (model.py)
        self._body_last = (last.weight.contiguous(), last.bias)
        # The hidden layer's memory, kept: a fresh [Nb, 64] a frame (12.6 MB for 49,193 Gaussians)
        # is a fresh mapping from the allocator, whose page faults cost more than the product.
        self._body_hidden = torch.empty_like(self._body_base)

    def _prepare_closim(self) -> None:
        avatar, closim = self.avatar, self.avatar.closim
        index, edges = avatar.cloth_index, avatar.cloth_edges
        first, last, width = closim.gcn[0], closim.gcn[-1], self.features.shape[1]
        influence = avatar.t_feature_influence[index]  # [Nc, P]
        self._adjacency = normalised_adjacency(edges, index.numel(), self.features.dtype)  # constant, cached
        # The first layer (any GraphConv is Â X W + b, whichever order it multiplies in) split in two.
        base = self._adjacency @ (self.features[index] @ first.weight[:width])
        self._gcn_base = base + _bias(first)
        self._gcn_influence = sparse_csr(self._adjacency @ influence)  # [Nc, P] (as the body's influence)
        self._gcn_weight = first.weight[width:].reshape(influence.shape[1], 6, -1)  # [P, 6, hidden]
        # The GRU's input projections of a pose: gates r and z (torch.nn.GRU's order) one product,
        # n another (an elementwise pass on a tensor of its own is faster than on a slice), the last
        # GraphConv's weight and bias folded in, and the hidden biases of r and z too; the hidden
        # projections likewise, with only n's bias left. The n gate's rows are doubled (_tanh_of_double_).
        gru, hidden = closim.gru, closim.config.hidden
        w_ih, b_ih, b_hh = gru.weight_ih_l0, gru.bias_ih_l0, gru.bias_hh_l0
        double = torch.ones(3 * hidden, 1, dtype=w_ih.dtype, device=w_ih.device)
        double[2 * hidden :] = 2.0
        folded = len(closim.gcn) > 1
        w_in = (w_ih @ last.weight.t() if folded else w_ih) * double  # [3 hidden, hidden]
        b_in = b_ih + w_ih @ last.bias if folded and last.bias is not None else b_ih.clone()
        b_in[: 2 * hidden] += b_hh[: 2 * hidden]
        b_in = b_in * double[:, 0]
        w_hh = gru.weight_hh_l0 * double
        rz, n = slice(0, 2 * hidden), slice(2 * hidden, 3 * hidden)
        self._w_in = ((w_in[rz].contiguous(), b_in[rz].contiguous()), (w_in[n].contiguous(), b_in[n].contiguous()))
        self._w_rz, self._w_n, self._b_hn = w_hh[rz].contiguous(), w_hh[n].contiguous(), 2.0 * b_hh[n]
        first, last = closim.mlp[0], closim.mlp[-1]  # Linear, ReLU, Linear (closim.py)
        self._mlp = (first.weight.contiguous(), first.bias, last.weight.contiguous(), last.bias)
        # Past the GCN every cloth Gaussian's GRU and MLP are its own: they run over blocks of rows.
        # For 8,402 cloth Gaussians three blocks take half the time of one on this project's CPUs
        # (docs/performance.md); for 5,655, two take a little less.
        count = -(-index.numel() // _BLOCK_ROWS)  # (a CloSim is driven only with a cloth set)
        size = -(-index.numel() // count)
        self._blocks = [slice(i, i + size) for i in range(0, index.numel(), size)]

    # ----- per pose -----------------------------------------------------------------------------------

    def _gru_inputs(self, poses: list[int], frame: int) -> list[tuple[tuple[torch.Tensor, torch.Tensor], ...]]:
        """The GRU's input projections of poses ``poses`` (the window of ``frame``), per block of rows
        ``([rows, 2·hidden]`` gates r and z with their hidden biases, ``[rows, hidden]`` gate n doubled).
        Kept ones are reused; the kept poses farthest from ``frame`` go first, so that frames asked for in
        order compute each pose once."""
        missing = [u for u in dict.fromkeys(poses) if u not in self._inputs]
        adjacency, layers = self._adjacency, self.avatar.closim.gcn
        for u in missing:  # one pose at a time: the products stay the size that runs fastest
            m = torch.einsum("pk,pko->po", from_rest(self._six[u]), self._gcn_weight)  # [P, hidden]
            z = torch.addmm(self._gcn_base, self._gcn_influence, m)
            for layer in layers[1:-1]:
                z = adjacency @ torch.relu_(z) @ layer.weight + _bias(layer)
            if len(layers) > 1:
                z = adjacency @ torch.relu_(z)  # the last layer's aggregation (its weight is folded)
            self._inputs[u] = tuple(tuple(_linear(z[rows], *w) for w in self._w_in) for rows in self._blocks)
        window = [self._inputs[u] for u in poses]
        for u in sorted(self._inputs, key=lambda u: abs(u - frame))[self.keep :]:
            del self._inputs[u]
        return window

    def _gru_step(self, gi: tuple[torch.Tensor, torch.Tensor], h: torch.Tensor | None) -> torch.Tensor:
        """One step of ``torch.nn.GRU`` from one block's input projections ``gi`` (:meth:`_gru_inputs`)
        and its state ``h [rows, hidden]`` (None: zero)."""
        gi_rz, gi_n = gi
        hidden = gi_n.shape[1]
        if h is None:
            rz = gi_rz.sigmoid()
            n = _tanh_of_double_(torch.addcmul(gi_n, rz[:, :hidden], self._b_hn))
            return torch.addcmul(n, rz[:, hidden:], n, value=-1.0)  # (1 − z) n
        rz = _linear(h, self._w_rz, None).add_(gi_rz).sigmoid_()
        n = _tanh_of_double_(torch.addcmul(gi_n, rz[:, :hidden], _linear(h, self._w_n, self._b_hn)))
        return torch.lerp(n, h, rz[:, hidden:])  # (1 − z) n + z h

    def _cloth_offsets(self, t: int) -> torch.Tensor:
        """``[Nc, 7]`` CloSim's offsets of frame ``t`` (its window from a zero state, at its α)."""
        window = window_indices(t, self.half_width, self.num_frames)
        alpha = window_position(window, t)
        avatar = self.avatar
        if self.windowed:
            root = root_motion_features(self.poses[window, 0], self.transl[window].to(self.poses.dtype), centre=1)
            offsets, _ = avatar.cloth_offsets(self._six[window], self.features, None, root)
            return interpolate_offsets(offsets, alpha)
        w1, b1, w2, b2 = self._mlp
        out = []
        for first, middle, last in zip(*self._gru_inputs(window, t), strict=True):  # block by block
            h1 = self._gru_step(first, None)
            a = _linear(h1, w1, b1, "relu")
            if alpha:  # the MLP's hidden layer at the window's two ends, lerped before its last (linear) layer
                h3 = self._gru_step(last, self._gru_step(middle, h1))
                a = torch.lerp(a, _linear(h3, w1, b1, "relu"), alpha)
            out.append(_linear(a, w2, b2))
        return torch.cat(out)

    def _body_offsets(self, t: int) -> torch.Tensor:
        """``[N, 3]`` the pose-dependent offsets of the non-cloth Gaussians in frame ``t``."""
        avatar = self.avatar
        out = self.features.new_zeros((avatar.num_gaussians, 3))
        if self.use_body_offsets and self._body_rows.numel():
            m = torch.einsum("pk,opk->po", from_rest(self._six[t]), self._body_weight)  # [P, 64]
            hidden = torch.addmm(self._body_base, self._body_influence, m, out=self._body_hidden).relu_()
            out.index_copy_(0, self._body_rows, _linear(hidden, *self._body_last))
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
        return [
            FrameOffsets(
                t,
                self._cloth_offsets(t) if self.use_closim else None,
                self._body_offsets(t),
                self._bone_transforms[t : t + 1],
            )
            for t in frames
        ]

    @torch.no_grad()
    def gaussians(self, t: int, garment: torch.Tensor | None = None) -> PosedGaussians:
        """Frame ``t`` posed: :func:`~.drive.drive_frame`'s ``gaussians`` (``garment [Vg, 3]`` as there)."""
        (frame,) = self.offsets([t])
        return self.avatar.posed(frame.bone_transforms, frame.cloth, frame.body, None, garment)
