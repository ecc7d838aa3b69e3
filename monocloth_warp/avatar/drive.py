"""Driving an avatar with body poses: the one forward pass that training, evaluation and animation share.

For a supervised (or rendered) frame ``t`` inside the pose window ``{T−Δt, T, T+Δt}``::

    joint features of the window  ─► CloSim ─► offsets [3, Nc, 7]  ─► lerp at α  ─┐
    joint features of frame t     ─► pose-dependent body offsets [N, 3]         ├─► canonical frame
    body.forward(pose_t, transl_t) ─► bone transforms [1, J, 4, 4] ──────────────┴─► LBS ─► PosedGaussians

Animation feeds consecutive windows and carries CloSim's recurrent state (``hidden``) across them.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from monocloth_warp.avatar.closim import interpolate_offsets, root_motion_features

from .model import GaussianAvatar
from .render import PosedGaussians


@dataclass
class DrivenFrame:
    gaussians: PosedGaussians
    offsets: torch.Tensor | None  # [3, Nc, 7] CloSim offsets of the window, or None without CloSim
    body_offsets: torch.Tensor  # [N, 3]
    bone_transforms: torch.Tensor  # [1, J, 4, 4]
    body_verts: torch.Tensor  # [1, V, 3] the posed body mesh (base template)
    hidden: torch.Tensor | None  # [Nc, hidden] CloSim's state after the window


def joint_features(body, pose: torch.Tensor) -> torch.Tensor:
    """``pose [B, J, 3, 3]`` → the pose-feature joints' 6D rotations ``[B, 21, 6]``."""
    return body.pose_feature(pose).reshape(pose.shape[0], -1, 6)


def drive_frame(
    avatar: GaussianAvatar,
    body,
    window_pose: torch.Tensor,
    pose: torch.Tensor,
    transl: torch.Tensor,
    alpha: float,
    *,
    use_closim: bool = True,
    use_body_offsets: bool = True,
    hidden: torch.Tensor | None = None,
    cloth_prob: torch.Tensor | None = None,
    features: torch.Tensor | None = None,
    garment: torch.Tensor | None = None,
    window_transl: torch.Tensor | None = None,
) -> DrivenFrame:
    """Pose the avatar for one frame.

    Args:
        window_pose: ``[3, J, 3, 3]`` poses at ``T−Δt, T, T+Δt`` (CloSim's input).
        pose, transl: ``[1, J, 3, 3]`` and ``[1, 3]``: the pose of the frame to produce.
        alpha: the frame's normalised time in the window, in [0, 1] (0: ``T−Δt``, 1: ``T+Δt``).
        use_closim: predict cloth offsets (False: LBS only, the paper's "w/o Δ*").
        use_body_offsets: add the pose-dependent offsets of the non-cloth Gaussians.
        hidden: CloSim's recurrent state from the previous window (animation), or None.
        cloth_prob: ``[N]`` composited as the cloth channel (default: the cloth set as 0/1).
        features: the avatar's canonical features, if the caller already computed them.
        garment: ``[Vg, 3]`` the avatar's garment mesh simulated to this frame
            (:func:`~monocloth_warp.avatar.garment.simulate_garment`), for an avatar with one; None
            skins the garment's rest shape instead.
        window_transl: ``[3, 3]`` root translations at ``T−Δt, T, T+Δt``; needed when the avatar's
            CloSim reads the root's motion (``root_motion``), ignored otherwise.
    """
    features = avatar.canonical_features() if features is None else features
    six = joint_features(body, torch.cat([window_pose, pose]))
    offsets, offset_t, new_hidden = None, None, hidden
    if use_closim and bool(avatar.cloth.any()):
        root = None
        if avatar.closim.config.reads_root:
            if window_transl is None or window_transl.shape != (window_pose.shape[0], 3):
                got = None if window_transl is None else list(window_transl.shape)
                raise ValueError(
                    f"window_transl: expected the window's root translations [{window_pose.shape[0]}, 3] "
                    f"(the avatar's CloSim reads the root's motion), got {got}"
                )
            root = root_motion_features(window_pose[:, 0], window_transl.to(window_pose.dtype), centre=1)
        offsets, new_hidden = avatar.cloth_offsets(six[:3], features, hidden, root)
        offset_t = interpolate_offsets(offsets, alpha)
    if use_body_offsets:
        body_offsets = avatar.body_offsets(six[3], features)
    else:
        body_offsets = features.new_zeros((avatar.num_gaussians, 3))
    bone_transforms, body_verts = body.forward(pose, transl=transl, check_values=False)
    gaussians = avatar.posed(bone_transforms, offset_t, body_offsets, cloth_prob, garment)
    return DrivenFrame(gaussians, offsets, body_offsets, bone_transforms, body_verts, new_hidden)


def check_sequence(body, poses: torch.Tensor, transl: torch.Tensor) -> None:
    """Raise ``ValueError`` unless ``poses [T, J, 3, 3]`` (``J`` the body's joints) and ``transl [T, 3]``
    make one pose sequence."""
    if poses.dim() != 4 or poses.shape[1:] != (body.num_joints, 3, 3):
        raise ValueError(f"poses: expected [T, {body.num_joints}, 3, 3], got {list(poses.shape)}")
    if transl.shape != (poses.shape[0], 3):
        raise ValueError(f"transl: expected [{poses.shape[0]}, 3], got {list(transl.shape)}")


def window_half_width(seconds: float, fps: float) -> int:
    """CloSim's window half-width Δ in frames for Δt = ``seconds`` at ``fps`` (0 s: single-frame windows).

    ``max(1, round(Δt · fps))``, as the fit counts it; animating at another frame rate keeps Δt in
    seconds, so CloSim sees poses as far apart in time as it did in training.
    """
    if not seconds >= 0:
        raise ValueError(f"seconds: expected a window half-width >= 0, got {seconds}")
    if not fps > 0:
        raise ValueError(f"fps: expected a positive frame rate, got {fps}")
    return 0 if seconds == 0 else max(1, round(seconds * fps))


def window_indices(frame: int, half_width: int, num_frames: int) -> list[int]:
    """``[T−Δ, T, T+Δ]`` around ``frame``, clamped to the sequence."""
    return [max(0, frame - half_width), frame, min(num_frames - 1, frame + half_width)]


def window_position(window: list[int], frame: int) -> float:
    """``α`` of ``frame`` in ``window = [lo, T, hi]``: ``(frame − lo) / (hi − lo)``, the weight of
    :func:`~monocloth_warp.avatar.closim.interpolate_offsets`. 0.5 at the centre of a full window;
    a window clamped at the sequence's ends puts ``T`` at 0 or 1 (where its own pose is); 0 when
    ``lo == hi`` (single-frame input, where every ``α`` gives the same offsets)."""
    lo, hi = window[0], window[-1]
    return (frame - lo) / max(1, hi - lo)
