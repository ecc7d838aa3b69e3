"""Per-frame body pose refinement: learnable corrections of noisy monocular pose estimates.

Pose estimates from one video are noisy, so the avatar fit learns a small correction per frame, and
at evaluation time the poses of held-out frames are fitted with the avatar frozen (the protocol of
peers such as GART and 3DGS-Avatar). For frame ``f``, corrected joint ``j`` and root translation:

    pose'[f, j] = R(δ[f, j]) @ pose[f, j]        transl'[f] = transl[f] + τ[f]

in the body module's parameterisation (:mod:`~monocloth_warp.body.kinematics`: ``pose[f, j]`` is
the joint's rotation in its parent's rest-aligned frame, so ``R(δ)`` turns the joint's subtree
about the joint, in that frame, after the estimate). ``δ`` are axis-angle vectors in radians and
``τ`` metres (world frame); both start at zero, the identity. Joints left out keep their estimate.

Why axis-angle: three numbers per joint, zero is the identity, the map is smooth there (roma's
small-angle branch), and ``|δ|²`` is the squared geodesic angle of the correction; corrections stay
far below π, where 6-D residuals would be the safer choice.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import NamedTuple

import roma
import torch
from torch import nn

from monocloth_warp.kernels import checks

from .base import BodyModel, _check_rotations
from .rig import SEMANTIC_JOINTS

FrameIndices = torch.Tensor | Sequence[int] | int | None


class PoseCorrections(nn.Module):
    """Learnable per-frame corrections of ``F`` pose estimates (module docstring).

    Args:
        pose: ``[F, J, 3, 3]`` estimated rotations (float32/float64), the body module's parameterisation.
        transl: ``[F, 3]`` estimated root translations, metres, same dtype and device.
        joints: indices of the ``K`` corrected joints (unique, in ``[0, J)``), or None for all ``J``.
            :meth:`for_body` picks them by name.
        translation: learn the root translation correction (False keeps ``transl`` as given).
        translation_scale: metres that weigh like one radian in :meth:`regularizer`.
        knot_spacing: frames between the knots of the corrections (1: one correction per frame). With
            ``s > 1`` the parameters are ``M = ⌈(F − 1) / s⌉ + 1`` knots at frames ``0, s, 2s, …`` and
            a frame's correction is the linear interpolation of its two knots (``δ`` and ``τ`` alike):
            a correction that varies slowly over time, which every frame between two knots informs.
            Frames are in time order. :func:`fit_poses` needs one correction per frame.

    Attributes:
        rotations: ``[M, K, 3]`` parameter, the axis-angle corrections ``δ`` (radians) of the knots
            (``M = F`` with ``knot_spacing`` 1).
        translations: ``[M, 3]`` parameter, ``τ`` (metres); frozen when ``translation`` is False.
        base_pose / base_transl / joint_indices: buffers holding the estimates and corrected joints.
        basis: ``[F, M]`` buffer, each frame's interpolation weights of the knots (None with spacing 1).
    """

    def __init__(
        self,
        pose: torch.Tensor,
        transl: torch.Tensor,
        joints: Sequence[int] | torch.Tensor | None = None,
        *,
        translation: bool = True,
        translation_scale: float = 0.1,
        knot_spacing: int = 1,
    ) -> None:
        super().__init__()
        checks.tensor("pose", pose, checks.FLOATS)
        checks.tensor("transl", transl, checks.FLOATS)
        shapes = checks.Shapes()
        shapes.check("pose", pose, ("F", "J", 3, 3))
        shapes.check("transl", transl, ("F", 3))
        checks.same_dtype("pose", pose, transl=transl)
        checks.same_device("pose", pose, transl=transl)
        if shapes["F"] == 0:
            raise ValueError("pose: expected at least one frame, got F=0")
        checks.finite("pose", pose)
        checks.finite("transl", transl)
        _check_rotations(pose)
        if not translation_scale > 0:
            raise ValueError(f"translation_scale: expected a positive length in metres, got {translation_scale}")
        num_joints = shapes["J"]
        index = torch.arange(num_joints) if joints is None else torch.as_tensor(joints)
        if index.dim() != 1 or index.numel() == 0 or index.dtype not in checks.INTS:
            raise ValueError(f"joints: expected a non-empty 1-D list of joint indices, got {joints!r}")
        checks.index_range("joints", index, num_joints, "joints in pose")
        if index.unique().numel() != index.numel():
            raise ValueError(f"joints: expected unique joint indices, got {index.tolist()}")
        if isinstance(knot_spacing, bool) or not isinstance(knot_spacing, int) or knot_spacing < 1:
            raise ValueError(f"knot_spacing: expected a whole number of frames >= 1, got {knot_spacing!r}")
        self.translation_scale = float(translation_scale)
        self.knot_spacing = knot_spacing
        self.register_buffer("base_pose", pose.detach().clone())
        self.register_buffer("base_transl", transl.detach().clone())
        self.register_buffer("joint_indices", index.to(device=pose.device, dtype=torch.int64))
        basis = None if knot_spacing == 1 else knot_basis(shapes["F"], knot_spacing).to(pose)
        self.register_buffer("basis", basis)
        knots = shapes["F"] if basis is None else basis.shape[1]
        zeros = torch.zeros((knots, index.numel(), 3), dtype=pose.dtype, device=pose.device)
        self.rotations = nn.Parameter(zeros)
        self.translations = nn.Parameter(torch.zeros((knots, 3), dtype=pose.dtype, device=pose.device),
                                         requires_grad=translation)  # fmt: skip

    @classmethod
    def for_body(
        cls,
        body: BodyModel,
        pose: torch.Tensor,
        transl: torch.Tensor,
        joints: str | Sequence[str] = "body",
        **options,
    ) -> PoseCorrections:
        """Corrections for a body model's joints chosen by name.

        Args:
            body: the body model the poses belong to.
            pose, transl: as in the constructor, with ``J = body.num_joints``.
            joints: ``"body"`` (default) — the root and the 21 SMPL-X body joints (their drive bones
                on Anny), hands and face excluded; ``"all"`` — every joint; or a list of joint names.
            options: ``translation``, ``translation_scale``.
        """
        if joints == "body":
            index = [body.data.bone(name) for name in SEMANTIC_JOINTS]
        elif joints == "all":
            index = None
        elif isinstance(joints, str):
            raise ValueError(f"joints: expected 'body', 'all' or a list of joint names, got {joints!r}")
        else:
            index = [body.joint_index(name) for name in joints]
        if pose.dim() == 4 and pose.shape[1] != body.num_joints:
            raise ValueError(f"pose: expected [F, {body.num_joints}, 3, 3] for {body.name!r}, got {list(pose.shape)}")
        return cls(pose, transl, index, **options)

    @property
    def num_frames(self) -> int:
        return self.base_pose.shape[0]

    def frame_corrections(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Every frame's ``δ [F, K, 3]`` and ``τ [F, 3]`` (the parameters themselves with spacing 1)."""
        if self.basis is None:
            return self.rotations, self.translations
        return torch.einsum("fm,mkc->fkc", self.basis, self.rotations), self.basis @ self.translations

    def check_frames(self, frame_indices: FrameIndices) -> torch.Tensor:
        """``[B]`` int64 frame indices on this module's device, validated (None: all frames).

        The range check reads the indices back: pass CPU indices (a sampler's) to keep it off the device.
        """
        if frame_indices is None:
            return torch.arange(self.num_frames, device=self.rotations.device)
        index = frame_indices if isinstance(frame_indices, torch.Tensor) else torch.as_tensor(frame_indices)
        if index.dtype not in checks.INTS:
            raise TypeError(f"frame_indices: expected integer frame indices, got dtype {index.dtype}")
        if index.dim() == 0:
            index = index[None]
        if index.dim() != 1:
            raise ValueError(f"frame_indices: expected a 1-D tensor of frame indices, got shape {list(index.shape)}")
        checks.index_range("frame_indices", index, self.num_frames, "frames in these corrections")
        return index.to(device=self.rotations.device, dtype=torch.int64)

    def forward(self, frame_indices: FrameIndices = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Corrected ``pose [B, J, 3, 3]`` and ``transl [B, 3]`` of frames (None: all ``F``), differentiable."""
        index = self.check_frames(frame_indices)
        rotations, translations = self.frame_corrections()
        return self.compose(index, rotations[index], translations[index])

    def compose(
        self, index: torch.Tensor, rotations: torch.Tensor, translations: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Apply given corrections (``rotations [B, K, 3]``, ``translations [B, 3]``) to the estimates of
        validated frames ``index [B]`` (from :meth:`check_frames`); what :meth:`forward` and
        :func:`fit_poses` share."""
        pose = self.base_pose[index]
        corrected = roma.rotvec_to_rotmat(rotations) @ pose[:, self.joint_indices]
        pose = pose.index_copy(1, self.joint_indices, corrected)
        return pose, self.base_transl[index] + translations

    def regularizer(self, frame_indices: FrameIndices = None, *, smoothness: float = 0.0) -> torch.Tensor:
        """Scalar penalty pulling the corrections of frames (None: all) toward zero and toward each other.

        ``mean_f (Σ_j |δ[f, j]|² + |τ[f] / s|²)`` with ``s`` = ``translation_scale``, plus ``smoothness``
        times the same measure of the differences to frames ``f − 1`` and ``f + 1`` (frames are in time
        order). Neighbours act as constants, so an optimiser step on a batch moves only the batch's
        frames; over all ``F`` frames the gradient of the temporal term is that of
        ``Σ_f |c[f + 1] − c[f]|² / F``, the squared differences of consecutive frames.
        """
        index = self.check_frames(frame_indices)
        rotations, translations = self.frame_corrections()
        return _penalty(rotations, translations, index, self.translation_scale, 1.0, smoothness)

    def extra_repr(self) -> str:
        knots = "" if self.basis is None else f", knots={self.rotations.shape[0]} (every {self.knot_spacing} frames)"
        return (
            f"frames={self.num_frames}, joints={self.joint_indices.numel()}/{self.base_pose.shape[1]}, "
            f"translation={self.translations.requires_grad}{knots}"
        )


def knot_basis(frames: int, spacing: int) -> torch.Tensor:
    """``[frames, M]`` float64 weights of linear interpolation between knots every ``spacing`` frames
    (knots at ``0, spacing, 2·spacing, …``, the last at or after frame ``frames − 1``); rows sum to 1."""
    knots = -(-(frames - 1) // spacing) + 1  # ⌈(frames − 1) / spacing⌉ + 1
    position = torch.arange(frames, dtype=torch.float64) / spacing
    left = position.floor().long().clamp(max=knots - 1)
    frac = position - left
    basis = torch.zeros((frames, knots), dtype=torch.float64)
    basis[torch.arange(frames), left] = 1.0 - frac
    right = (left + 1).clamp(max=knots - 1)
    basis[torch.arange(frames), right] += frac
    return basis


def _penalty(
    rotations: torch.Tensor,
    translations: torch.Tensor,
    index: torch.Tensor,
    scale: float,
    magnitude: float,
    smoothness: float,
) -> torch.Tensor:
    """``magnitude`` × the magnitude term + ``smoothness`` × the temporal term of
    :meth:`PoseCorrections.regularizer`, for the rows ``index`` of full ``[F, K, 3]`` / ``[F, 3]`` tensors."""
    rot, tra = rotations[index], translations[index] / scale
    value = magnitude * (rot.square().sum((-1, -2)) + tra.square().sum(-1)).mean()
    if smoothness:
        frames = rotations.shape[0]
        rot_c, tra_c = rotations.detach(), translations.detach() / scale
        terms = []
        for step in (-1, 1):
            neighbour = index + step
            valid = ((neighbour >= 0) & (neighbour < frames)).to(rot.dtype)
            neighbour = neighbour.clamp(0, frames - 1)
            diff = (rot - rot_c[neighbour]).square().sum((-1, -2)) + (tra - tra_c[neighbour]).square().sum(-1)
            terms.append(valid * diff)
        value = value + smoothness * (terms[0] + terms[1]).mean()
    return value


@dataclasses.dataclass(frozen=True)
class PoseFitConfig:
    """How :func:`fit_poses` optimises (Adam, a fixed number of steps per chunk of frames).

    Attributes:
        steps: Adam steps per chunk.
        rotation_lr: learning rate of the axis-angle corrections (radians per step, roughly).
        translation_lr: learning rate of the translation corrections (metres per step, roughly).
        regularization: weight of the magnitude term of :meth:`PoseCorrections.regularizer`.
        smoothness: weight of its temporal term (frames of one chunk see each other's current values).
        chunk_size: frames optimised together (one loss call per step sees them all); None: all at once.
            Chunks are independent fits, run one after the other.
    """

    steps: int = 100
    rotation_lr: float = 1e-2
    translation_lr: float = 2e-3
    regularization: float = 0.0
    smoothness: float = 0.0
    chunk_size: int | None = None

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError(f"steps: expected at least 1, got {self.steps}")
        for name in ("rotation_lr", "translation_lr"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: expected a positive learning rate, got {getattr(self, name)}")
        for name in ("regularization", "smoothness"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name}: expected a non-negative weight, got {getattr(self, name)}")
        if self.chunk_size is not None and self.chunk_size < 1:
            raise ValueError(f"chunk_size: expected at least 1 or None, got {self.chunk_size}")


class FittedPoses(NamedTuple):
    """Result of :func:`fit_poses`: refined ``pose [B, J, 3, 3]`` and ``transl [B, 3]`` (detached) of the
    fitted frames in the order given, and ``losses [C, steps]``: the closure's value at each step of
    each of the ``C`` chunks (before that step's update)."""

    pose: torch.Tensor
    transl: torch.Tensor
    losses: torch.Tensor


LossFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]


def fit_poses(
    corrections: PoseCorrections,
    loss_fn: LossFn,
    frame_indices: FrameIndices = None,
    config: PoseFitConfig = PoseFitConfig(),
) -> FittedPoses:
    """Fit the corrections of some frames to a loss, everything else frozen (test-time pose fitting).

    Only the rows of ``frame_indices`` in ``corrections.rotations`` / ``.translations`` are optimised (from
    their current values) and written back in place; other frames, and any parameter the closure
    uses, are left alone (the closure should run under the avatar's eval mode, its parameters need
    no gradient).

    Args:
        corrections: the frames' estimates and corrections, e.g. a fresh :class:`PoseCorrections` of
            the held-out frames' estimated poses.
        loss_fn: ``loss_fn(pose [B, J, 3, 3], transl [B, 3], frame_indices [B] int64) -> scalar``,
            differentiable in ``pose`` and ``transl``: e.g. render the frozen avatar in these poses
            and compare with the frames' images.
        frame_indices: the frames to fit (unique indices; None: all).
        config: steps, learning rates, regularisation, chunking.

    Returns:
        :class:`FittedPoses` ``(pose, transl, losses)``.
    """
    if corrections.basis is not None:
        raise ValueError(
            f"corrections: fit_poses fits one correction per frame; these have knots every "
            f"{corrections.knot_spacing} frames (build them with knot_spacing=1)"
        )
    index = corrections.check_frames(frame_indices)
    if index.numel() == 0:
        raise ValueError("frame_indices: expected at least one frame to fit")
    if index.unique().numel() != index.numel():
        raise ValueError("frame_indices: expected unique frames (each frame's correction is fitted once)")
    chunk = config.chunk_size or index.numel()
    learn_translation = corrections.translations.requires_grad
    losses = []
    for chunk_index in index.split(chunk):
        rot = corrections.rotations.detach()[chunk_index].clone().requires_grad_(True)
        tra = corrections.translations.detach()[chunk_index].clone().requires_grad_(learn_translation)
        groups = [{"params": [rot], "lr": config.rotation_lr}]
        if learn_translation:
            groups.append({"params": [tra], "lr": config.translation_lr})
        optimizer = torch.optim.Adam(groups)
        history = []
        for step in range(config.steps):
            optimizer.zero_grad(set_to_none=True)
            pose, transl = corrections.compose(chunk_index, rot, tra)
            loss = loss_fn(pose, transl, chunk_index)
            if step == 0:
                _check_loss(loss)
            history.append(loss.detach())
            if config.regularization or config.smoothness:
                # Full-size tensors so that the smoothness term sees the current values of the chunk.
                all_rot = corrections.rotations.detach().index_put((chunk_index,), rot)
                all_tra = corrections.translations.detach().index_put((chunk_index,), tra)
                scale = corrections.translation_scale
                loss = loss + _penalty(all_rot, all_tra, chunk_index, scale, config.regularization, config.smoothness)
            loss.backward()
            optimizer.step()
        with torch.no_grad():
            corrections.rotations[chunk_index] = rot
            corrections.translations[chunk_index] = tra
        losses.append(torch.stack(history))
    with torch.no_grad():
        pose, transl = corrections(index)
    return FittedPoses(pose, transl, torch.stack(losses))


def _check_loss(loss: object) -> None:
    if not isinstance(loss, torch.Tensor) or loss.numel() != 1:
        shape = list(loss.shape) if isinstance(loss, torch.Tensor) else type(loss).__name__
        raise TypeError(f"loss_fn: expected a scalar tensor, got {shape}")
    if not loss.requires_grad:
        raise ValueError("loss_fn: its result does not depend on pose or transl (no gradient to follow)")
