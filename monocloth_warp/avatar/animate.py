"""Animating an avatar with a new motion, and posing it for novel views.

:func:`drive_motion` is the animation loop around :func:`~monocloth_warp.avatar.drive.drive_frame`
(the forward pass the fit trained): frame ``t`` is driven with CloSim's pose window
``[t−Δ, t, t+Δ]`` (clamped to the motion; Δ from the avatar file's ``window_seconds`` at the
motion's frame rate), and its offsets are interpolated at the frame's place α in the window (½ away
from the motion's ends), one of the queries the fit supervises (it samples ``t`` anywhere in a
window). The GRU's final state after frame ``t``'s window is the initial state of frame ``t+1``'s,
so the garment's response carries the motion's history beyond one window. Frames come one at a
time, so a video of any length is rendered in constant memory.

:func:`render_motion` renders the driven frames from one camera per frame. Motions and single poses
are named by specs (:func:`motion_from_spec`, :func:`pose_from_spec`): a ``.npz`` file in any layout
:func:`~monocloth_warp.body.load_motion` reads, a built-in motion, ``rest`` or ``canonical``.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import torch

from monocloth_warp.body import Motion, builtin_motion, list_motions, load_motion
from monocloth_warp.errors import UserError

from .drive import DrivenFrame, check_sequence, drive_frame, window_indices, window_position
from .garment import simulate_garment
from .model import GaussianAvatar
from .render import PosedGaussians, render
from .views import box_centre

MOTION_SPECS = "MOTION.npz | BUILTIN (e.g. walk, jumping_jacks)"
POSE_SPECS = "rest | canonical | MOTION.npz:FRAME | builtin:NAME:FRAME"


def drive_motion(
    avatar: GaussianAvatar,
    body,
    poses: torch.Tensor,
    transl: torch.Tensor,
    half_width: int,
    *,
    use_closim: bool = True,
    carry_state: bool = True,
    stop: int | None = None,
    fps: float | None = None,
) -> Iterator[DrivenFrame]:
    """Drive the avatar through a pose sequence, one :class:`DrivenFrame` per frame, in order.

    Args:
        avatar: the avatar (its device). body: the body model it was fitted with, same device.
        poses: ``[T, J, 3, 3]`` rotations in the body's parameterisation; transl: ``[T, 3]`` metres.
        half_width: CloSim's window half-width Δ in frames (:func:`window_half_width`).
        use_closim: False poses the garment by LBS only (the paper's "w/o Δ*").
        carry_state: pass each window's final GRU state on to the next frame (False: every window
            starts from zero, as in training).
        stop: drive only frames ``0 … stop − 1`` (their windows still see the frames after them).
        fps: the motion's frame rate; needed for an avatar with a garment mesh, which is simulated
            along the motion first (:func:`~monocloth_warp.avatar.garment.simulate_garment`, from its
            build pose through a settling pre-roll into the first frame).

    Gradients flow as in training (a refit may use them); wrap the loop in ``torch.no_grad()`` to render.
    The garment's simulation carries none.
    """
    check_sequence(body, poses, transl)
    num_frames = poses.shape[0]
    count = num_frames if stop is None else min(stop, num_frames)
    track = None
    if avatar.has_garment and count:
        if fps is None:
            raise ValueError("fps: the avatar has a garment mesh, which is simulated at the motion's frame rate")
        track = simulate_garment(avatar, body, poses[:count], transl[:count], fps)
    features = avatar.canonical_features()
    hidden = None
    for t in range(count):
        window = window_indices(t, half_width, num_frames)
        frame = drive_frame(
            avatar,
            body,
            poses[window],
            poses[t : t + 1],
            transl[t : t + 1],
            window_position(window, t),
            use_closim=use_closim,
            hidden=hidden if carry_state else None,
            features=features,
            garment=None if track is None else track[t],
            window_transl=transl[window],
        )
        hidden = frame.hidden
        yield frame


def subject_targets(avatar: GaussianAvatar, body, poses: torch.Tensor, transl: torch.Tensor) -> torch.Tensor:
    """Where cameras aim in each frame, ``[T, 3]`` float64 CPU: the centre of the avatar's canonical
    bounding box carried rigidly by the root bone (``poses [T, J, 3, 3]``, ``transl [T, 3]``)."""
    centre = box_centre(avatar.canonical_positions())
    with torch.no_grad():
        bone_transforms, _ = body.forward(poses, transl=transl, check_values=False)
    root = bone_transforms[:, 0].detach().double().cpu()
    return root[:, :3, :3] @ centre + root[:, :3, 3]


@torch.no_grad()
def framing_points(
    avatar: GaussianAvatar, body, poses: torch.Tensor, transl: torch.Tensor, targets: torch.Tensor, samples: int = 24
) -> torch.Tensor:
    """What cameras that follow ``targets`` must keep in view over a motion, relative to the target:
    the posed body mesh over ``samples`` evenly spaced frames and the avatar's canonical Gaussians
    (a loose garment reaches beyond the body), ``[M, 3]`` float64 CPU; pass it to
    :func:`~.views.spec_cameras` as the points to frame.

    ``poses [T, J, 3, 3]``, ``transl [T, 3]``, ``targets [T, 3]`` (from :func:`subject_targets`).
    """
    frames = torch.linspace(0, poses.shape[0] - 1, min(samples, poses.shape[0])).round().long()
    index = frames.to(poses.device)
    _, verts = body.forward(poses[index], transl=transl[index], check_values=False)
    posed = (verts.detach().double().cpu() - targets[frames][:, None]).reshape(-1, 3)
    canonical = avatar.canonical_positions().detach().double().cpu()
    return torch.cat([posed, canonical - box_centre(canonical)])


@torch.no_grad()
def pose_frame(
    avatar: GaussianAvatar, body, motion: Motion, frame: int, half_width: int, *, use_closim: bool = True
) -> DrivenFrame:
    """Frame ``frame`` of ``motion`` as its animation shows it (driven through frames ``0 … frame``)."""
    poses, transl = motion.poses, motion.transl
    *_, last = drive_motion(
        avatar, body, poses, transl, half_width, use_closim=use_closim, stop=frame + 1, fps=motion.fps
    )
    return last


@torch.no_grad()
def render_views(
    gaussians: PosedGaussians,
    Ks: torch.Tensor,
    viewmats: torch.Tensor,
    width: int,
    height: int,
    background: tuple[float, float, float] = (1.0, 1.0, 1.0),
) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
    """One frame seen from cameras ``Ks [C, 3, 3]``, ``viewmats [C, 4, 4]`` (world→camera, OpenCV):
    ``(rgb [H, W, 3] on the background, alpha [H, W, 1])`` per camera, on the Gaussians' device."""
    device = gaussians.means.device
    bg = torch.tensor(background, dtype=torch.float32, device=device)
    for K, viewmat in zip(Ks.to(device, torch.float32), viewmats.to(device, torch.float32), strict=True):
        out = render(gaussians, viewmat[None], K[None], width, height, bg, channels="rgb")
        yield out.rgb[0], out.alpha[0]


@dataclass
class RenderedFrame:
    rgb: torch.Tensor  # [H, W, 3] in [0, 1], composited on the background
    alpha: torch.Tensor  # [H, W, 1]
    frame: DrivenFrame


@torch.no_grad()
def render_motion(
    avatar: GaussianAvatar,
    body,
    motion: Motion,
    Ks: torch.Tensor,
    viewmats: torch.Tensor,
    width: int,
    height: int,
    half_width: int,
    *,
    background: tuple[float, float, float] = (1.0, 1.0, 1.0),
    use_closim: bool = True,
    carry_state: bool = True,
) -> Iterator[RenderedFrame]:
    """Render every frame of ``motion`` (on ``body``'s joints) from its camera ``Ks[t]``, ``viewmats[t]``.

    ``Ks [T, 3, 3]`` and ``viewmats [T, 4, 4]`` (world→camera, OpenCV; any float dtype, any device:
    they are moved to the avatar's). Yields :class:`RenderedFrame` one at a time.
    """
    num_frames = motion.num_frames
    if Ks.shape != (num_frames, 3, 3) or viewmats.shape != (num_frames, 4, 4):
        raise ValueError(
            f"Ks, viewmats: expected one camera per frame, [{num_frames}, 3, 3] and [{num_frames}, 4, 4], "
            f"got {list(Ks.shape)} and {list(viewmats.shape)}"
        )
    device = avatar.t_verts.device
    Ks, viewmats = Ks.to(device, torch.float32), viewmats.to(device, torch.float32)
    bg = torch.tensor(background, dtype=torch.float32, device=device)
    frames = drive_motion(
        avatar, body, motion.poses, motion.transl, half_width, use_closim=use_closim, carry_state=carry_state,
        fps=motion.fps,
    )  # fmt: skip
    for t, frame in enumerate(frames):
        out = render(frame.gaussians, viewmats[t : t + 1], Ks[t : t + 1], width, height, bg, channels="rgb")
        yield RenderedFrame(out.rgb[0], out.alpha[0], frame)


# ------------------------------------------------------------------------------ motion and pose specs


def motion_from_spec(spec: str, body, fps: float | None = None) -> Motion:
    """A motion on ``body``'s joints (its device and dtype) from a spec (:data:`MOTION_SPECS`).

    ``fps`` resamples it (slerp) to that frame rate; built-in motions are generated at it (default 30).
    Raises :class:`UserError` for an unknown name, an unreadable file or joints the body lacks.
    """
    name = spec.removeprefix("builtin:")
    try:
        if spec.endswith(".npz"):
            motion = load_motion(Path(spec))
            if fps is not None:
                motion = motion.resample(fps)
        elif name in list_motions(include_held_out=True):
            motion = builtin_motion(name, body, fps=30.0 if fps is None else fps)
        else:
            raise UserError(
                f"motion: expected a .npz file or a built-in motion "
                f"({', '.join(list_motions(include_held_out=True))}), got {spec!r}"
            )
        return motion.for_body(body)
    except UserError:
        raise
    except ValueError as err:
        raise UserError(f"motion {spec}: {err}") from None


def pose_from_spec(spec: str, body) -> tuple[Motion, int]:
    """A pose from a spec (:data:`POSE_SPECS`) as ``(motion, frame)``: the frame of a motion on ``body``'s joints.

    ``rest`` (identity rotations) and ``canonical`` (the pose of the avatar's template: its Gaussians
    stay where they are) are one-frame motions with no translation. ``MOTION.npz:FRAME`` and
    ``builtin:NAME:FRAME`` (``FRAME`` may be left out: 0) keep the whole motion, so that CloSim sees
    the frame's window and history.
    """
    if spec in ("rest", "canonical"):
        pose = body.identity_pose(1) if spec == "rest" else body.canonical_pose[None].clone()
        transl = torch.zeros(1, 3, dtype=body.dtype, device=body.device)
        return Motion(pose, transl, 30.0, body.joint_names, spec), 0
    source, frame = spec, 0
    head, sep, tail = spec.rpartition(":")
    if sep and (tail.isdigit() or tail.startswith("-")):
        if not tail.isdigit():
            raise UserError(f"pose: expected a frame index >= 0 after ':', got {spec!r}")
        source, frame = head, int(tail)
    if not (source.endswith(".npz") or source.startswith("builtin:")):
        raise UserError(f"pose: expected {POSE_SPECS}, got {spec!r}")
    motion = motion_from_spec(source, body)
    if frame >= motion.num_frames:
        raise UserError(f"pose {spec}: frame {frame} is past the motion's end ({motion.num_frames} frames)")
    return motion, frame


def truncate(motion: Motion, frames: int) -> Motion:
    """The first ``frames`` frames of a motion."""
    return Motion(motion.poses[:frames], motion.transl[:frames], motion.fps, motion.joint_names, motion.name)
