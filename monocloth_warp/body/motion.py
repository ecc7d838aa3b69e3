"""Motions: sequences of poses and root translations — files, resampling, and built-in motions.

A :class:`Motion` holds ``poses [T, J, 3, 3]`` in the project's pose parameterisation
(:mod:`monocloth_warp.body.kinematics`), ``transl [T, 3]`` (metres), a frame rate and the joint
names the poses refer to.

``.npz`` layouts read by :func:`load_motion`:

* **project** (written by :meth:`Motion.save`): ``poses`` ``[T, J, 3, 3]`` rotations (or ``[T, J, 3]``
  axis-angle), ``transl [T, 3]``, ``fps`` (scalar), ``joint_names [J]`` (strings).
* **SMPL-X** (smplx-style keys, axis-angle, flat-hand convention): ``global_orient [T, 3]``,
  ``body_pose [T, 63]`` (or ``[T, 21, 3]``), optionally ``jaw_pose``, ``leye_pose``, ``reye_pose``
  ``[T, 3]``, ``left_hand_pose``, ``right_hand_pose`` ``[T, 45]``; ``transl [T, 3]``; and ``fps`` or
  ``mocap_framerate``. Absent parts stay at the rest pose.
* **AMASS**: ``poses [T, 165]`` (SMPL-X joint order) or ``[T, 156]`` (SMPL-H: body and hands),
  ``trans [T, 3]``, ``mocap_framerate``.

Interpolation is geodesic (slerp) per joint rotation and linear for the translation.
:func:`smooth_poses` low-passes a pose sequence in time (the jitter of per-frame monocular
estimates): a Gaussian-weighted local-linear fit per joint on the rotation manifold, and of the
translations.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import roma
import torch

from monocloth_warp.atomic import write_npz
from monocloth_warp.kernels import checks

from .kinematics import slerp

if TYPE_CHECKING:
    from .base import BodyModel

_ROTATION_TOLERANCE = 1e-3


@dataclasses.dataclass(frozen=True)
class Motion:
    """A motion: ``poses [T, J, 3, 3]``, ``transl [T, 3]`` on one device and float dtype.

    Attributes:
        poses: per-frame rotations of the joints in ``joint_names``.
        transl: per-frame root translation (metres, world frame: y up).
        fps: frames per second.
        joint_names: the ``J`` joints the poses refer to.
        name: a label (file stem or built-in name).
    """

    poses: torch.Tensor
    transl: torch.Tensor
    fps: float
    joint_names: tuple[str, ...]
    name: str = "motion"

    def __post_init__(self) -> None:
        checks.tensor("poses", self.poses, checks.FLOATS)
        checks.tensor("transl", self.transl, checks.FLOATS)
        shapes = checks.Shapes(J=len(self.joint_names))
        shapes.check("poses", self.poses, ("T", "J", 3, 3))
        shapes.check("transl", self.transl, ("T", 3))
        checks.same_dtype("poses", self.poses, transl=self.transl)
        checks.same_device("poses", self.poses, transl=self.transl)
        if shapes["T"] < 1:
            raise ValueError(f"motion {self.name!r}: expected at least one frame")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"fps: expected a positive frame rate, got {self.fps}")
        if len(set(self.joint_names)) != len(self.joint_names):
            raise ValueError(f"joint_names: duplicate names in motion {self.name!r}")
        checks.finite("poses", self.poses)
        checks.finite("transl", self.transl)
        eye = torch.eye(3, dtype=self.poses.dtype, device=self.poses.device)
        error = (self.poses.transpose(-1, -2) @ self.poses - eye).abs().amax()
        if float(error) > _ROTATION_TOLERANCE or bool((torch.linalg.det(self.poses) <= 0).any()):
            raise ValueError(
                f"poses: motion {self.name!r} holds matrices that are not rotations (|RᵀR - I| = {error:.3g})"
            )

    @property
    def num_frames(self) -> int:
        return self.poses.shape[0]

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return (self.num_frames - 1) / self.fps

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> Motion:
        return dataclasses.replace(self, poses=self.poses.to(device, dtype), transl=self.transl.to(device, dtype))

    def sample(self, times: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Poses ``[N, J, 3, 3]`` and translations ``[N, 3]`` at ``times [N]`` seconds in ``[0, duration]``."""
        checks.tensor("times", times, checks.FLOATS)
        if times.dim() != 1:
            raise ValueError(f"times: expected a 1-D tensor of seconds, got shape {list(times.shape)}")
        times = times.to(self.poses.device, self.poses.dtype)
        eps = 1e-6 / self.fps
        if times.numel() and (float(times.min()) < -eps or float(times.max()) > self.duration + eps):
            raise ValueError(
                f"times: expected values in [0, {self.duration:.4g}] s (motion {self.name!r}), "
                f"got [{float(times.min()):.4g}, {float(times.max()):.4g}]"
            )
        position = (times * self.fps).clamp(0, self.num_frames - 1)
        low = position.floor().long().clamp(max=max(self.num_frames - 2, 0))
        high = (low + 1).clamp(max=self.num_frames - 1)
        frac = position - low
        poses = slerp(self.poses[low], self.poses[high], frac[:, None].expand(-1, len(self.joint_names)))
        transl = torch.lerp(self.transl[low], self.transl[high], frac[:, None])
        return poses, transl

    def resample(self, fps: float) -> Motion:
        """The motion at another frame rate, over the same duration (last frame at or before its end)."""
        if not fps > 0:
            raise ValueError(f"fps: expected a positive frame rate, got {fps}")
        count = int(np.floor(self.duration * fps + 1e-9)) + 1
        times = torch.arange(count, dtype=self.poses.dtype, device=self.poses.device) / fps
        poses, transl = self.sample(times)
        return dataclasses.replace(self, poses=poses, transl=transl, fps=float(fps))

    def for_body(self, body: BodyModel) -> Motion:
        """This motion on a body model's joints (its order; joints the motion lacks stay at rest).

        Raises ``ValueError`` for joints the body does not have, naming them.
        """
        unknown = [n for n in self.joint_names if n not in body.joint_names]
        if unknown:
            raise ValueError(
                f"motion {self.name!r} names joints that body model {body.name!r} lacks: {unknown[:8]}"
                f"{' …' if len(unknown) > 8 else ''} (is it a motion for another skeleton?)"
            )
        poses = torch.eye(3, dtype=body.dtype, device=body.device).repeat(self.num_frames, body.num_joints, 1, 1)
        index = torch.tensor([body.joint_names.index(n) for n in self.joint_names], device=body.device)
        poses[:, index] = self.poses.to(body.device, body.dtype)
        return Motion(poses, self.transl.to(body.device, body.dtype), self.fps, body.joint_names, self.name)

    def smoothed(self, sigma_seconds: float) -> Motion:
        """This motion low-passed in time by :func:`smooth_poses` (``sigma_seconds`` the kernel's
        standard deviation; 0 returns the motion unchanged)."""
        if not (np.isfinite(sigma_seconds) and sigma_seconds >= 0):
            raise ValueError(f"sigma_seconds: expected seconds >= 0, got {sigma_seconds}")
        poses, transl = smooth_poses(self.poses, self.transl, sigma_seconds * self.fps)
        return dataclasses.replace(self, poses=poses, transl=transl)

    def save(self, path: str | Path) -> None:
        """Write the project layout (module docstring), atomically."""
        write_npz(
            Path(path),
            {
                "poses": self.poses.detach().cpu().numpy(),
                "transl": self.transl.detach().cpu().numpy(),
                "fps": np.array(self.fps),
                "joint_names": np.array(self.joint_names),
            },
            compress=True,
        )


def smooth_poses(
    poses: torch.Tensor, transl: torch.Tensor, sigma_frames: float, *, iterations: int = 2
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(poses [T, J, 3, 3], transl [T, 3])`` low-passed in time: a local-linear fit under a Gaussian
    of standard deviation ``sigma_frames`` frames (truncated at 3σ), per joint on the rotation manifold.

    At frame ``t`` each joint's neighbouring rotations ``R_k`` are taken to the tangent space of the
    current estimate ``R`` (``v_k = log(Rᵀ R_k)``), a straight line ``a + b (k − t)`` is fitted to them
    by weighted least squares and ``R ← R · exp(a)``, ``iterations`` times from the frame's own
    rotation; translations get the same fit in ℝ³. Away from the ends the kernel is symmetric and this
    is the weighted (Karcher) mean; where the sequence ends it is cut and the line's slope keeps a
    moving joint from being pulled back towards the inside (no lag at the first and last frames).
    Motion at constant angular velocity about a fixed axis, and a straight walk, pass unchanged.
    ``sigma_frames = 0`` returns the inputs unchanged. Per-frame pose estimates of a monocular video
    jitter from frame to frame: this is the temporal filter such pipelines apply before use.
    """
    checks.tensor("poses", poses, checks.FLOATS)
    checks.tensor("transl", transl, checks.FLOATS)
    shapes = checks.Shapes()
    shapes.check("poses", poses, ("T", "J", 3, 3))
    shapes.check("transl", transl, ("T", 3))
    if not (np.isfinite(sigma_frames) and sigma_frames >= 0):
        raise ValueError(f"sigma_frames: expected a standard deviation in frames >= 0, got {sigma_frames}")
    if iterations < 1:
        raise ValueError(f"iterations: expected at least 1 Gauss–Newton step, got {iterations}")
    frames = poses.shape[0]
    radius = min(int(np.ceil(3.0 * sigma_frames)), frames - 1)
    if sigma_frames == 0 or radius < 1:
        return poses, transl
    offsets = torch.arange(-radius, radius + 1, device=poses.device)
    index = torch.arange(frames, device=poses.device)[:, None] + offsets  # [T, K]
    inside = (index >= 0) & (index < frames)
    weights = torch.exp(-0.5 * (offsets.to(poses.dtype) / sigma_frames) ** 2)[None] * inside
    # The intercept of a weighted straight-line fit is Σ_k c_k v_k with c = w (S2 − S1 d) / (S0 S2 − S1²).
    d = offsets.to(poses.dtype)[None]
    s0, s1, s2 = ((weights * d**n).sum(dim=1, keepdim=True) for n in (0, 1, 2))
    coeff = weights * (s2 - s1 * d) / (s0 * s2 - s1**2)  # [T, K]; Σ_k c_k = 1, Σ_k c_k d_k = 0
    index = index.clamp(0, frames - 1)
    neighbours = poses[index]  # [T, K, J, 3, 3]
    mean = poses
    for _ in range(iterations):
        step = roma.rotmat_to_rotvec(mean[:, None].transpose(-1, -2) @ neighbours)  # [T, K, J, 3]
        mean = mean @ roma.rotvec_to_rotmat((coeff[..., None, None] * step).sum(dim=1))
    return mean, (coeff[..., None] * transl[index]).sum(dim=1)


def pose_jitter(poses: torch.Tensor, transl: torch.Tensor) -> dict[str, float]:
    """How much a pose sequence jitters from frame to frame, told apart from how fast it moves.

    White noise of standard deviation ``s`` per axis adds ``6 s²`` to the mean square of the second
    difference at any lag; smooth motion adds ``a²`` at lag 1 and ``16 a²`` at lag 2. From the two
    lags' mean squares ``D1``, ``D2``: ``s² = (16 D1 − D2) / 90`` per axis and ``a² = (D2 − D1) / 15``.
    Rotations in the tangent space (the joints that move at all, the median over them), translations
    in metres. Returns ``{"rotation_noise", "rotation_accel"}`` (radians per axis, per frame²) and
    ``{"transl_noise", "transl_accel"}`` (metres); all 0 for fewer than 5 frames.
    """
    checks.tensor("poses", poses, checks.FLOATS)
    shapes = checks.Shapes()
    shapes.check("poses", poses, ("T", "J", 3, 3))
    shapes.check("transl", transl, ("T", 3))
    out = dict.fromkeys(("rotation_noise", "rotation_accel", "transl_noise", "transl_accel"), 0.0)
    if poses.shape[0] < 5:
        return out
    p, t = poses.double(), transl.double()

    def rotation(lag: int) -> torch.Tensor:  # [J]: mean over frames of |second difference|², summed over axes
        before = roma.rotmat_to_rotvec(p[: -2 * lag].transpose(-1, -2) @ p[lag:-lag])
        after = roma.rotmat_to_rotvec(p[lag:-lag].transpose(-1, -2) @ p[2 * lag :])
        return ((after - before) ** 2).sum(-1).mean(0)

    def translation(lag: int) -> torch.Tensor:
        return ((t[2 * lag :] - 2 * t[lag:-lag] + t[: -2 * lag]) ** 2).sum(-1).mean()

    d1, d2 = rotation(1), rotation(2)
    moving = d1 > 1e-12
    if bool(moving.any()):
        out["rotation_noise"] = float(((16 * d1 - d2) / 270).clamp_min(0).sqrt()[moving].median())
        out["rotation_accel"] = float(((d2 - d1) / 45).clamp_min(0).sqrt()[moving].median())
    t1, t2 = translation(1), translation(2)
    out["transl_noise"] = float(((16 * t1 - t2) / 270).clamp_min(0).sqrt())
    out["transl_accel"] = float(((t2 - t1) / 45).clamp_min(0).sqrt())
    return out


def auto_smoothing(
    poses: torch.Tensor, transl: torch.Tensor, *, floor: float = 0.5, jitter: dict[str, float] | None = None
) -> float:
    """The temporal kernel (σ in frames) for :func:`smooth_poses` that a sequence's own jitter asks for.

    With per-axis noise ``s`` and motion ``a`` (:func:`pose_jitter`, of the rotations), a Gaussian
    local-linear filter leaves the noise's variance ``s² / (2√π σ)`` and a bias ``σ² a / 2``; their sum
    is least at ``σ⁵ = s² / (2√π a²)``. Below ``floor`` frames the gain is negligible and 0 is
    returned (clean poses stay exactly as stored); at most 3 frames. ``jitter``: the sequence's
    :func:`pose_jitter`, when the caller has it already.
    """
    jitter = pose_jitter(poses, transl) if jitter is None else jitter
    noise, accel = jitter["rotation_noise"], max(jitter["rotation_accel"], 1e-6)
    sigma = (noise**2 / (2 * np.sqrt(np.pi) * accel**2)) ** 0.2
    return 0.0 if sigma < floor else float(min(sigma, 3.0))


def _smplx_joint_names() -> tuple[str, ...]:
    from .smplx_model import SMPLX_JOINTS

    return SMPLX_JOINTS


def _rotations(name: str, values: np.ndarray, frames: int, joints: int, path: Path) -> torch.Tensor:
    """``[T, joints, 3, 3]`` from rotation matrices or axis-angle of a file's array."""
    values = np.asarray(values, dtype=np.float64)
    if values.shape in ((frames, joints, 3, 3),):
        return torch.from_numpy(values)
    if values.shape in ((frames, joints * 3), (frames, joints, 3)):
        return roma.rotvec_to_rotmat(torch.from_numpy(values.reshape(frames, joints, 3)))
    raise ValueError(
        f"{path}: {name} has shape {list(values.shape)}, expected [{frames}, {joints}, 3, 3] rotations "
        f"or [{frames}, {joints * 3}] / [{frames}, {joints}, 3] axis-angle"
    )


def _frame_rate(npz, path: Path, fps: float | None) -> float:
    for key in ("fps", "mocap_framerate", "mocap_frame_rate"):
        if key in npz.files:
            return float(npz[key])
    if fps is None:
        raise ValueError(f"{path}: no frame rate stored (fps or mocap_framerate); pass fps=")
    return float(fps)


def load_motion(path: str | Path, *, fps: float | None = None, dtype: torch.dtype = torch.float32) -> Motion:
    """Read a motion ``.npz`` in any layout of the module docstring (CPU tensors of ``dtype``).

    Args:
        path: the file.
        fps: frame rate for files that store none (a stored one wins).
        dtype: float type of the returned tensors.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"motion file not found: {path}")
    with np.load(path, allow_pickle=False) as npz:
        keys = set(npz.files)
        if "joint_names" in keys:
            names = tuple(str(n) for n in npz["joint_names"])
            frames = len(npz["transl"]) if "transl" in keys else len(npz["poses"])
            poses = _rotations("poses", npz["poses"], frames, len(names), path)
            transl = npz["transl"] if "transl" in keys else np.zeros((frames, 3))
        elif "global_orient" in keys or "body_pose" in keys:
            names = _smplx_joint_names()
            frames = len(npz["body_pose"] if "body_pose" in keys else npz["global_orient"])
            poses = torch.eye(3, dtype=torch.float64).repeat(frames, len(names), 1, 1)
            layout = {
                "global_orient": (0, 1),
                "body_pose": (1, 21),
                "jaw_pose": (22, 1),
                "leye_pose": (23, 1),
                "reye_pose": (24, 1),
                "left_hand_pose": (25, 15),
                "right_hand_pose": (40, 15),
            }
            for key, (start, count) in layout.items():
                if key in keys:
                    poses[:, start : start + count] = _rotations(key, npz[key], frames, count, path)
            transl = npz["transl"] if "transl" in keys else np.zeros((frames, 3))
        elif "poses" in keys and npz["poses"].ndim == 2 and npz["poses"].shape[1] in (165, 156):
            names = _smplx_joint_names()
            raw = npz["poses"]
            frames = len(raw)
            if raw.shape[1] == 165:
                poses = _rotations("poses", raw, frames, 55, path)
            else:  # SMPL-H: 22 body joints and 30 hand joints, no jaw or eyes
                poses = torch.eye(3, dtype=torch.float64).repeat(frames, len(names), 1, 1)
                poses[:, :22] = _rotations("poses[:, :66]", raw[:, :66], frames, 22, path)
                poses[:, 25:] = _rotations("poses[:, 66:]", raw[:, 66:], frames, 30, path)
            transl = npz["trans"] if "trans" in keys else np.zeros((frames, 3))
        else:
            raise ValueError(
                f"{path}: unrecognised motion layout (keys {sorted(keys)}); expected poses + joint_names, "
                "SMPL-X keys (global_orient, body_pose, ...) or AMASS poses [T, 165 | 156]"
            )
        rate = _frame_rate(npz, path, fps)
    transl = np.asarray(transl, dtype=np.float64)
    if transl.shape != (frames, 3):
        raise ValueError(f"{path}: translation has shape {list(transl.shape)}, expected [{frames}, 3]")
    return Motion(poses.to(dtype), torch.from_numpy(transl).to(dtype), rate, names, path.stem)
