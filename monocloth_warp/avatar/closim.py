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

The 21 joints are relative rotations: they do not see the body turn or travel, which is what swings
a skirt (its inertia). With ``root_motion`` (this project's extension; the paper's input is the 126
above) every frame of the window also gets the root's motion relative to the window's centre frame,
in that frame's axes: its rotation (6D, zero at the centre) and its displacement (metres), the same
9 numbers for every Gaussian (:func:`root_motion_features`).

Concatenated per Gaussian next to 96 canonical features, those inputs barely move CloSim: fitted to
a video, or even regressed directly onto a swinging skirt's displacement, it learns a static offset
(docs/fidelity.md). With ``motion_basis = K`` (this project's extension) CloSim adds a factorised
term that learns the swing in a few hundred steps, as pose-corrective blend shapes do::

    c_t  = W · GRU_m([root_t ‖ joints_t] over the window)          K numbers per frame, global
    B[n] = GCN_b(feat_cano, E_cloth)[n]                            K × 3 per Gaussian, zero at start
    Δx_t[n] += B[n]⊤ c_t

``joints_t`` are the 21 joints' 6D rotations minus the identity's (not weighted per Gaussian): the
motion code hears the whole body, the basis says how each Gaussian answers it.

The GRU's hidden state is returned, so animation can carry it across consecutive windows.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import torch
from torch import nn

from monocloth_warp.body.kinematics import rotation_6d
from monocloth_warp.kernels import GraphConv, gcn_aggregate

CANONICAL_FEATURES = 96
POSE_FEATURES = 126  # 21 joints × 6D rotation
ROOT_FEATURES = 9  # the root's rotation (6D) and displacement (3) relative to the window's centre frame
OFFSET_CHANNELS = 7  # Δx (3), Δc (3), Δs (1)
MATMUL_PRECISIONS = ("float32", "bfloat16", "auto")


@functools.cache
def native_bfloat16() -> bool:
    """Whether this CPU multiplies bfloat16 matrices in hardware (AVX-512 BF16 or AMX tiles; torch's own
    probes, False where this torch has none)."""
    probes = (getattr(torch.cpu, name, None) for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported"))
    return any(bool(probe()) for probe in probes if probe is not None)


def matmul_precision(name: str, matmul: str) -> bool:
    """Whether a ``matmul`` setting (one of :data:`MATMUL_PRECISIONS`; ``name`` is its field, for the
    error) means bfloat16 operands on this machine's CPU: ``bfloat16``, or ``auto`` where the CPU has them
    natively (:func:`native_bfloat16`)."""
    if matmul not in MATMUL_PRECISIONS:
        raise ValueError(f"{name}: expected one of {MATMUL_PRECISIONS}, got {matmul!r}")
    return matmul == "bfloat16" or (matmul == "auto" and native_bfloat16())


def dense(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None, low: bool = False) -> torch.Tensor:
    """``x @ weight (+ bias)`` in ``x``'s dtype; with ``low``, the product from bfloat16 operands (summed in
    float32 by oneDNN, rounded to bfloat16: about 3 significant digits), widened back before the bias is
    added. Its backward's products take bfloat16 operands too; the gradients reach ``x``, ``weight`` and
    ``bias`` in their own dtype."""
    if not low:
        return torch.mm(x, weight) if bias is None else torch.addmm(bias, x, weight)
    out = torch.mm(x.bfloat16(), weight.bfloat16()).to(x.dtype)
    return out if bias is None else out + bias


@dataclass(frozen=True)
class CloSimConfig:
    """Sizes of CloSim (the paper's values are the defaults)."""

    hidden: int = 128
    gcn_layers: int = 2
    mlp_hidden: int = 128
    # Offsets start at zero and grow as training needs them; the last layer is scaled by this.
    init_scale: float = 1e-3
    # Feed the root's motion over the window (ROOT_FEATURES more inputs; module docstring). Off is the
    # paper's input, and what avatar files that predate the option hold.
    root_motion: bool = False
    # K of the factorised motion term (module docstring); 0: none (the paper's CloSim, and avatar files
    # that predate the option). motion_hidden: its window GRU's width.
    motion_basis: int = 0
    motion_hidden: int = 64
    # The operands of the GRU's and the MLP's dense products on the CPU (:func:`dense`): ``float32``, or
    # ``bfloat16`` (oneDNN's native bfloat16 products, ~4× faster where the CPU has AVX-512 BF16 or AMX;
    # emulated, and slower, where it has neither), or ``auto``: bfloat16 where the CPU has it natively
    # (:func:`native_bfloat16`). Other devices compute in float32 whatever this says. Avatar files that
    # predate the option load as float32.
    matmul: str = "float32"

    def __post_init__(self) -> None:
        if self.motion_basis < 0 or self.motion_hidden < 1:
            raise ValueError(
                f"closim: expected motion_basis ≥ 0 and motion_hidden ≥ 1, got {self.motion_basis} and "
                f"{self.motion_hidden}"
            )
        matmul_precision("closim.matmul", self.matmul)  # a bad value raises, naming the field

    def low_precision(self) -> bool:
        """Whether the CPU forward takes bfloat16 operands (``matmul``, resolved on this machine)."""
        return matmul_precision("closim.matmul", self.matmul)

    @property
    def reads_root(self) -> bool:
        """Whether CloSim takes the root's motion (``root_motion`` or the motion term)."""
        return self.root_motion or self.motion_basis > 0


def from_rest(six: torch.Tensor) -> torch.Tensor:
    """6D rotations ``[..., 6]`` minus the identity's, so that the rest pose gives zero features."""
    return six - rotation_6d(torch.eye(3, dtype=six.dtype, device=six.device))


def pose_features(joint_6d: torch.Tensor, influence: torch.Tensor) -> torch.Tensor:
    """Per-Gaussian pose features ``[T, N, 6·P]`` from joint rotations and per-Gaussian joint influence.

    Args:
        joint_6d: ``[T, P, 6]`` 6D rotations of the pose-feature joints (P = 21 for 126-d), as
            :meth:`monocloth_warp.body.BodyModel.pose_feature` returns them (reshaped).
        influence: ``[N, P]`` non-negative influence of each joint on each Gaussian (rows sum to ≤ 1).
    """
    return _weighted_pose(from_rest(joint_6d), influence)


def _weighted_pose(pose: torch.Tensor, influence: torch.Tensor) -> torch.Tensor:
    """``influence ⊗ pose``: ``pose [T, P, 6]`` (minus the identity's), ``influence [N, P]`` → ``[T, N, 6·P]``."""
    return (influence[None, :, :, None] * pose[:, None]).reshape(pose.shape[0], influence.shape[0], -1)


def root_motion_features(root_rotation: torch.Tensor, transl: torch.Tensor, centre: int) -> torch.Tensor:
    """The root's motion over a pose window relative to its frame ``centre``: ``[T, 9]``.

    Args:
        root_rotation: ``[T, 3, 3]`` the root joint's rotation in each frame of the window (world axes).
        transl: ``[T, 3]`` the root translation of each frame (metres, world axes).
        centre: the frame the motion is measured from (1 for the window ``T−Δt, T, T+Δt``).

    Returns:
        Per frame ``t``: the 6D rotation of ``R_c⊤ R_t`` minus the identity's, and ``R_c⊤ (p_t − p_c)``;
        zeros at the centre, and independent of the world frame's choice (a camera frame or a floor
        frame give the same features).
    """
    if root_rotation.dim() != 3 or root_rotation.shape[1:] != (3, 3):
        raise ValueError(f"root_rotation: expected shape [T, 3, 3], got {list(root_rotation.shape)}")
    if transl.shape != (root_rotation.shape[0], 3):
        raise ValueError(f"transl: expected shape [{root_rotation.shape[0]}, 3], got {list(transl.shape)}")
    if not 0 <= centre < root_rotation.shape[0]:
        raise ValueError(f"centre: expected a frame of the window in [0, {root_rotation.shape[0]}), got {centre}")
    frame = root_rotation[centre].transpose(-1, -2)
    turn = from_rest(rotation_6d(frame @ root_rotation))
    travel = (frame @ (transl - transl[centre]).unsqueeze(-1)).squeeze(-1)
    return torch.cat([turn, travel], dim=-1)


class CloSim(nn.Module):
    """GCN → GRU → MLP over the cloth Gaussians of one garment graph.

    Shapes: ``feat_cano [N, 96]``, the pose ``[T, 21, 6]`` and each joint's influence ``[N, 21]`` (the pose
    features are ``influence ⊗ pose``, :func:`pose_features`), ``edges [E, 2]`` (indices into the N cloth
    Gaussians), with ``root_motion`` also ``root [T, 9]`` → offsets ``[T, N, 7]`` and the final hidden
    state ``[N, hidden]``.
    """

    def __init__(self, config: CloSimConfig = CloSimConfig()) -> None:
        super().__init__()
        self.config = config
        inputs = CANONICAL_FEATURES + POSE_FEATURES + (ROOT_FEATURES if config.root_motion else 0)
        widths = [inputs] + [config.hidden] * config.gcn_layers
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
        if config.motion_basis > 0:
            k = config.motion_basis
            self.motion_gru = nn.GRU(ROOT_FEATURES + POSE_FEATURES, config.motion_hidden, batch_first=True)
            self.motion_code = nn.Linear(config.motion_hidden, k)
            self.basis = nn.ModuleList([GraphConv(CANONICAL_FEATURES, config.hidden), GraphConv(config.hidden, 3 * k)])
            with torch.no_grad():  # the term starts at zero, as the offsets do
                self.basis[-1].weight.zero_()

    def forward(
        self,
        feat_cano: torch.Tensor,
        pose: torch.Tensor,
        influence: torch.Tensor,
        edges: torch.Tensor,
        hidden: torch.Tensor | None = None,
        root: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Offsets ``[T, N, 7]`` and the final hidden state ``[N, hidden]``.

        Args:
            feat_cano: ``[N, 96]`` canonical features of the cloth Gaussians.
            pose: ``[T, P, 6]`` the pose-feature joints' 6D rotations minus the identity's
                (:func:`from_rest`; P = 21), one row per window frame. The GCN's pose input is
                ``influence ⊗ pose`` (:func:`pose_features`); the motion term hears ``pose`` itself.
            influence: ``[N, P]`` each joint's influence on each Gaussian.
            edges: ``[E, 2]`` the cloth graph (indices into the N Gaussians).
            hidden: ``[N, hidden]`` the GRU's state from the previous window, or None (zero).
            root: ``[T, 9]`` the root's motion (:func:`root_motion_features`), when
                :attr:`CloSimConfig.reads_root`.

        The first graph convolution is linear in its input ``[feat_cano ‖ influence ⊗ pose_t (‖ root_t)]``,
        so it is computed as ``Â F W_c + (Â influence) M_t (+ (Â 1) root_t W_r)`` with
        ``M_t [P, hidden]`` the pose contracted with ``W_p``: the canonical part once per window, not per
        frame, and the pose part from ``N × P`` numbers instead of ``N × 126``. The last graph
        convolution's weight is folded into the GRU's input projections, and a GRU step from a zero
        state needs no hidden projection: the same math as ``GraphConv`` layers on the concatenated
        input followed by ``torch.nn.GRU`` (``tests/avatar/test_closim.py`` compares the two). That
        is the CPU's path; on other devices, whose steps are bound by launches rather than arithmetic,
        the concatenated formulation runs (:func:`forward_as_written`: fewer, larger launches than the
        per-frame, per-gate products of the split one). On the CPU the GRU's and the MLP's products take
        bfloat16 operands when :meth:`CloSimConfig.low_precision` says so (the graph aggregations and
        everything between the products stay in the inputs' dtype).
        """
        num_frames, num_joints = pose.shape[:2]
        num_nodes = feat_cano.shape[0]
        if feat_cano.dim() != 2 or feat_cano.shape[1] != CANONICAL_FEATURES:
            raise ValueError(f"feat_cano: expected shape [N, {CANONICAL_FEATURES}], got {list(feat_cano.shape)}")
        if pose.dim() != 3 or pose.shape[1] * pose.shape[2] != POSE_FEATURES or pose.shape[2] != 6:
            raise ValueError(f"pose: expected shape [T, {POSE_FEATURES // 6}, 6], got {list(pose.shape)}")
        if influence.shape != (num_nodes, num_joints):
            raise ValueError(f"influence: expected shape [{num_nodes}, {num_joints}], got {list(influence.shape)}")
        config = self.config
        if config.reads_root and (root is None or root.shape != (num_frames, ROOT_FEATURES)):
            got = None if root is None else list(root.shape)
            raise ValueError(f"root: expected the root's motion [{num_frames}, {ROOT_FEATURES}] (root_motion or "
                             f"motion_basis), got {got}")  # fmt: skip
        if not config.reads_root and root is not None:
            raise ValueError("root: this CloSim reads no root motion (root_motion off, no motion_basis); expected None")
        if num_nodes == 0:
            empty = feat_cano.new_zeros((num_frames, 0, OFFSET_CHANNELS))
            return empty, feat_cano.new_zeros((0, self.config.hidden))
        if feat_cano.device.type != "cpu":
            return forward_as_written(self, feat_cano, pose, influence, edges, hidden, root)
        z = self.first_layer(feat_cano, pose, influence, edges, root)  # T × [N, hidden], before the ReLU
        for layer in self.gcn[1:-1]:
            z = [layer(torch.relu(x), edges, check_values=False) for x in z]
        if len(self.gcn) > 1:  # the last layer's aggregation; its weight is folded into the GRU's inputs
            z = [gcn_aggregate(torch.relu(x), edges, check_values=False) for x in z]
        weights, biases = self.gru_input_weights()
        low = config.low_precision()
        (first, _, last), h, offsets = self.mlp, hidden, []
        for x in z:
            h = self.gru_step(tuple(dense(x, w, b, low) for w, b in zip(weights, biases, strict=True)), h, low)
            hidden_mlp = torch.relu(dense(h, first.weight.t(), first.bias, low))
            offsets.append(dense(hidden_mlp, last.weight.t(), last.bias, low))  # self.mlp(h)
        offsets = torch.stack(offsets)  # [T, N, 7]
        if config.motion_basis:
            joints = pose.reshape(num_frames, POSE_FEATURES)
            offsets = torch.cat([offsets[..., :3] + self.motion(feat_cano, edges, root, joints), offsets[..., 3:]], -1)
        return offsets, h

    def first_layer(self, feat_cano, pose, influence, edges, root=None) -> list[torch.Tensor]:
        """The first graph convolution of each window frame, ``T × [N, hidden]`` before its ReLU
        (:meth:`forward`'s arguments): ``Â F W_c + b + (Â influence) M_t (+ (Â 1) root_t W_r)``."""
        first, num_joints = self.gcn[0], pose.shape[1]
        rest = first.in_features - CANONICAL_FEATURES - POSE_FEATURES  # the root's inputs, or none
        w_cano, w_pose, w_root = first.weight.split([CANONICAL_FEATURES, POSE_FEATURES, rest])

        def aggregate(x: torch.Tensor) -> torch.Tensor:
            return gcn_aggregate(x, edges, check_values=False)

        base = aggregate(feat_cano) @ w_cano  # [N, hidden]
        if first.bias is not None:
            base = base + first.bias
        per_joint = torch.einsum("tpk,pko->tpo", pose, w_pose.reshape(num_joints, 6, -1))  # [T, P, hidden]
        spread = aggregate(influence)  # [N, P]
        if not self.config.root_motion:
            return [torch.addmm(base, spread, m) for m in per_joint.unbind(0)]
        ones = aggregate(feat_cano.new_ones((feat_cano.shape[0], 1)))  # Â 1, [N, 1]
        turns = (root @ w_root).unbind(0)  # T × [hidden]
        frames = zip(turns, per_joint.unbind(0), strict=True)
        return [torch.addmm(torch.addcmul(base, ones, r), spread, m) for r, m in frames]

    def gru_input_weights(self) -> tuple[tuple[torch.Tensor, ...], tuple[torch.Tensor, ...]]:
        """The GRU's input projections per gate (r, z, n: ``torch.nn.GRU``'s order) of the last graph
        convolution's aggregation, that layer's weight and bias folded in (of the first layer's output
        when there is one layer): weights ``3 × [hidden, hidden]`` and biases ``3 × [hidden]``, the
        hidden biases of r and z added to theirs (they are added to the same sum in every step)."""
        gru, width = self.gru, self.config.hidden
        w_ih, b_ih, b_hh = gru.weight_ih_l0.split(width), gru.bias_ih_l0.split(width), gru.bias_hh_l0.split(width)
        if len(self.gcn) == 1:
            weights, biases = [w.t() for w in w_ih], list(b_ih)
        else:
            last = self.gcn[-1]
            weights = [last.weight @ w.t() for w in w_ih]
            biases = [b if last.bias is None else torch.addmv(b, w, last.bias) for w, b in zip(w_ih, b_ih, strict=True)]
        return tuple(weights), (biases[0] + b_hh[0], biases[1] + b_hh[1], biases[2])

    def gru_step(self, inputs: tuple[torch.Tensor, ...], h: torch.Tensor | None, low: bool = False) -> torch.Tensor:
        """One step of ``torch.nn.GRU`` from the input projections ``inputs`` (gates r, z, n, each
        ``[N, hidden]``, the hidden biases of r and z added: :meth:`gru_input_weights`) and the state
        ``h [N, hidden]``, None for zero (no hidden projection then); ``low``: the hidden projections'
        products from bfloat16 operands (:func:`dense`)."""
        i_r, i_z, i_n = inputs
        b_hn = self.gru.bias_hh_l0[2 * self.config.hidden :]
        if h is None:
            r, z = torch.sigmoid(i_r), torch.sigmoid(i_z)
            n = torch.tanh(torch.addcmul(i_n, r, b_hn))
            return n - z * n  # (1 − z) n
        w_r, w_z, w_n = self.gru.weight_hh_l0.split(self.config.hidden)
        r = torch.sigmoid(dense(h, w_r.t(), i_r, low))
        z = torch.sigmoid(dense(h, w_z.t(), i_z, low))
        n = torch.tanh(torch.addcmul(i_n, r, dense(h, w_n.t(), b_hn, low)))
        return n + z * (h - n)  # (1 − z) n + z h

    def motion(self, feat_cano: torch.Tensor, edges: torch.Tensor, root: torch.Tensor, joints: torch.Tensor):
        """The factorised motion term ``[T, N, 3]`` (module docstring)."""
        code, _ = self.motion_gru(torch.cat([root, joints], -1)[None])
        code = self.motion_code(code[0])  # [T, K]
        b = torch.relu(self.basis[0](feat_cano, edges, check_values=False))
        b = self.basis[1](b, edges, check_values=False).reshape(feat_cano.shape[0], self.config.motion_basis, 3)
        return torch.einsum("tk,nkc->tnc", code, b)


def forward_as_written(
    closim: CloSim,
    feat_cano: torch.Tensor,
    pose: torch.Tensor,
    influence: torch.Tensor,
    edges: torch.Tensor,
    hidden: torch.Tensor | None = None,
    root: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """:meth:`CloSim.forward` as the paper writes it (and this project first computed it): the ``GraphConv``
    layers on each frame's concatenated input ``[feat_cano ‖ influence ⊗ pose (‖ root)]``
    (:func:`pose_features`), then ``torch.nn.GRU``. The same math in more work; the reference of the
    tests and of ``examples/benchmarks/bench_closim.py``. Same arguments, unchecked."""
    frames, n = pose.shape[0], feat_cano.shape[0]
    feat_pose = _weighted_pose(pose, influence)  # pose_features
    parts = [feat_cano.expand(frames, -1, -1), feat_pose]
    if closim.config.root_motion:
        parts.append(root[:, None].expand(-1, n, -1))
    z = torch.cat(parts, dim=-1)  # [T, N, 222 (+ 9)]
    for i, layer in enumerate(closim.gcn):
        z = layer(z, edges, check_values=False)
        if i < len(closim.gcn) - 1:
            z = torch.relu(z)
    out, h_last = closim.gru(z.transpose(0, 1), None if hidden is None else hidden[None])
    offsets = closim.mlp(out).transpose(0, 1)
    if closim.config.motion_basis:
        motion = closim.motion(feat_cano, edges, root, pose.reshape(frames, POSE_FEATURES))
        offsets = torch.cat([offsets[..., :3] + motion, offsets[..., 3:]], -1)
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
