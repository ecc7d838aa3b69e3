"""Built-in procedural motions, for any body model (Anny, the default subject's body, or SMPL-X).

They are written on the semantic joints (:mod:`monocloth_warp.body.rig`): each rotation goes to the
joint's drive bone. Arms are placed by their elevation in the frontal plane, measured from the
body's rest pose, so the same motion suits Anny's A-pose and SMPL-X's T-pose rests.

Anny ships one animation (``data/mpfb2/walkcycles/crappy_experimental_female.json``), but it keys
Blender IK controls (foot, knee, hand and elbow targets) of another rig (``default_no_toes``), so
playing it needs Blender's IK solver; the walk here is procedural instead.

Axes are the rest pose's (x toward the body's left, y up, z forward): a limb swings forward by a
rotation about −x (hips, shoulders, elbows; also ankle dorsiflexion) and a knee bends about +x;
a left limb moves outward about +z and a right one about −z; the body turns left about +y.

Every motion eases in over its first fraction of a second from a standing pose (arms lowered),
and :data:`HELD_OUT` motions are kept out of training: they exist for animation tests.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import torch

from .canonical import arm_elevation
from .kinematics import axis_rotation
from .motion import Motion

if TYPE_CHECKING:
    from .base import BodyModel

Rotations = dict[str, torch.Tensor]


def _rx(a: torch.Tensor) -> torch.Tensor:
    return axis_rotation((1.0, 0.0, 0.0), a)


def _ry(a: torch.Tensor) -> torch.Tensor:
    return axis_rotation((0.0, 1.0, 0.0), a)


def _rz(a: torch.Tensor) -> torch.Tensor:
    return axis_rotation((0.0, 0.0, 1.0), a)


def _ease(t: torch.Tensor, seconds: float) -> torch.Tensor:
    """Smoothstep from 0 at t = 0 to 1 at t = ``seconds``."""
    x = (t / seconds).clamp(0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


_SIDES = (("left", 1.0, 0.0), ("right", -1.0, math.pi))


def _arm(side: str, sign: float, elevation: torch.Tensor, rest: dict[str, float]) -> torch.Tensor:
    """Turn the upper arm (about the facing axis) to ``elevation`` radians above horizontal."""
    return _rz(sign * (elevation - rest[side]))


def _walk(t: torch.Tensor, rest: dict[str, float]) -> tuple[Rotations, torch.Tensor]:
    """A walk at 1.2 m/s along +z, 1.1 s per stride, arms swinging against the legs."""
    period, speed = 1.1, 1.2
    phase, ease = 2 * math.pi * t / period, _ease(t, 0.6)
    deg = math.radians
    rot: Rotations = {"pelvis": _ry(deg(6) * ease * torch.sin(phase)), "spine2": _ry(-deg(5) * ease * torch.sin(phase))}
    for side, sign, offset in _SIDES:
        p = phase + offset
        swing = torch.cos(p).clamp(min=0.0) ** 2  # knee bends while the thigh swings forward
        rot[f"{side}_hip"] = _rx(-deg(25) * ease * torch.sin(p))
        rot[f"{side}_knee"] = _rx((deg(5) + deg(55) * swing) * ease)
        rot[f"{side}_ankle"] = _rx(-deg(10) * ease * torch.sin(p - 0.6))
        lowered = _arm(side, sign, torch.full_like(t, deg(-75)), rest)
        rot[f"{side}_shoulder"] = _rx(-deg(20) * ease * torch.sin(p + math.pi)) @ lowered
        rot[f"{side}_elbow"] = _rx(-deg(15) - deg(15) * ease * (1 + torch.sin(p + math.pi)) / 2)
    forward = torch.cat([torch.zeros_like(t[:1]), speed * torch.cumulative_trapezoid(ease, t, dim=0)])
    bob = -0.02 * ease * (1 - torch.cos(2 * phase)) / 2
    sway = 0.02 * ease * torch.sin(phase)
    return rot, torch.stack([sway, bob, forward], -1)


def _turn_and_swing(t: torch.Tensor, rest: dict[str, float]) -> tuple[Rotations, torch.Tensor]:
    """Twists of ±100° about the vertical (4.6 rad/s at peak), arms swinging up and around."""
    period = 2.4
    phase, ease = 2 * math.pi * t / period, _ease(t, 0.8)
    deg = math.radians
    bend = ease * (1 - torch.cos(2 * phase)) / 2  # a dip at each reversal
    rot: Rotations = {
        "pelvis": _ry(deg(100) * ease * torch.sin(phase)),
        "spine1": _rz(deg(5) * ease * torch.sin(phase)),
    }
    for side, sign, offset in _SIDES:
        elevation = deg(-70) + deg(60) * bend
        swing = deg(35) * ease * torch.sin(2 * phase + offset)
        rot[f"{side}_shoulder"] = _rx(-swing) @ _arm(side, sign, elevation, rest)
        rot[f"{side}_elbow"] = _rx(torch.full_like(t, -deg(20)))
        rot[f"{side}_hip"] = _rx(-deg(8) * bend)
        rot[f"{side}_knee"] = _rx(deg(16) * bend)
        rot[f"{side}_ankle"] = _rx(-deg(8) * bend)
    transl = torch.stack([torch.zeros_like(t), -0.02 * bend, torch.zeros_like(t)], -1)
    return rot, transl


def _jumping_jacks(t: torch.Tensor, rest: dict[str, float]) -> tuple[Rotations, torch.Tensor]:
    """Jumping jacks, one per second: legs apart and arms overhead, then back, hopping each time."""
    period = 1.0
    phase, ease = 2 * math.pi * t / period, _ease(t, 0.5)
    deg = math.radians
    spread = ease * (1 - torch.cos(phase)) / 2
    rot: Rotations = {}
    for side, sign, _ in _SIDES:
        rot[f"{side}_hip"] = _rz(sign * deg(18) * spread)
        rot[f"{side}_ankle"] = _rz(-sign * deg(18) * spread)
        rot[f"{side}_shoulder"] = _arm(side, sign, deg(-75) + deg(140) * spread, rest)
        rot[f"{side}_knee"] = _rx(deg(12) * ease * (1 - torch.sin(phase).abs()))
    hop = 0.07 * ease * torch.sin(phase).abs()
    return rot, torch.stack([torch.zeros_like(t), hop, torch.zeros_like(t)], -1)


@dataclasses.dataclass(frozen=True)
class BuiltinMotion:
    """A procedural motion.

    ``make(times [T] seconds, rest arm elevations by side)`` returns rotations ``[T, 3, 3]`` by
    semantic joint and the root translation ``[T, 3]``.
    """

    name: str
    description: str
    duration: float
    held_out: bool
    make: Callable[[torch.Tensor, dict[str, float]], tuple[Rotations, torch.Tensor]]


BUILTIN_MOTIONS: dict[str, BuiltinMotion] = {
    m.name: m
    for m in (
        BuiltinMotion("walk", "walk cycle, 1.2 m/s forward, 1.1 s strides", 4.4, False, _walk),
        BuiltinMotion(
            "turn_and_swing", "±100° twists with swinging arms, a dip at each reversal", 4.8, False, _turn_and_swing
        ),
        BuiltinMotion(
            "jumping_jacks", "jumping jacks, one per second (held out for animation tests)", 3.0, True, _jumping_jacks
        ),
    )
}
HELD_OUT = tuple(name for name, m in BUILTIN_MOTIONS.items() if m.held_out)


def list_motions(include_held_out: bool = False) -> tuple[str, ...]:
    """Names of the built-in motions (without the held-out ones unless asked)."""
    return tuple(name for name, m in BUILTIN_MOTIONS.items() if include_held_out or not m.held_out)


def builtin_motion(name: str, body: BodyModel, *, fps: float = 30.0, duration: float | None = None) -> Motion:
    """A built-in motion for ``body`` (a :class:`~monocloth_warp.body.BodyModel`), on its device and dtype.

    Args:
        name: one of :func:`list_motions` (``include_held_out=True`` for all).
        fps: frames per second; duration: seconds (default: the motion's own, whole cycles).
    """
    if name not in BUILTIN_MOTIONS:
        raise ValueError(f"unknown built-in motion {name!r}; expected one of {tuple(BUILTIN_MOTIONS)}")
    if not fps > 0:
        raise ValueError(f"fps: expected a positive frame rate, got {fps}")
    spec = BUILTIN_MOTIONS[name]
    seconds = spec.duration if duration is None else float(duration)
    if not seconds >= 0:
        raise ValueError(f"duration: expected a non-negative number of seconds, got {duration}")
    t = torch.arange(int(math.floor(seconds * fps + 1e-9)) + 1, dtype=torch.float64) / fps
    rest = {side: arm_elevation(body.data, side) for side in ("left", "right")}
    rotations, transl = spec.make(t, rest)
    poses = torch.eye(3, dtype=torch.float64).repeat(len(t), body.num_joints, 1, 1)
    for semantic, rot in rotations.items():
        poses[:, body.data.bone(semantic)] = rot
    return Motion(
        poses.to(body.device, body.dtype), transl.to(body.device, body.dtype), float(fps), body.joint_names, name
    )
