"""Motions for synthetic subjects: built-in motions chained with cross-fades, walks bent into curves.

A :class:`Segment` takes ``duration`` seconds of a built-in motion (:mod:`monocloth_warp.body.
builtin_motions`) and optionally turns the subject's heading by ``turn_deg`` over that time, in
proportion to the distance walked, which bends a straight walk into an arc (a 360° turn walks a
circle). :func:`compose` chains segments: each one starts where the previous one left the subject
(position and heading), and consecutive segments cross-fade over ``blend`` seconds around the join
(joint rotations by slerp, root velocities and heights linearly), so the sequence has no jumps. The
result is a :class:`~monocloth_warp.body.Motion` in the body module's pose parameterisation.

World frame: y up; headings turn about +y (positive turns the subject to its left).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from monocloth_warp.body import BodyModel, Motion, builtin_motion, list_motions, slerp
from monocloth_warp.body.kinematics import axis_rotation


@dataclass(frozen=True)
class Segment:
    """``duration`` seconds of the built-in motion ``motion``, turning the heading by ``turn_deg``."""

    motion: str
    duration: float
    turn_deg: float = 0.0

    def __post_init__(self) -> None:
        if self.motion not in list_motions(include_held_out=True):
            raise ValueError(
                f"Segment.motion: unknown built-in motion {self.motion!r}; expected one of "
                f"{list_motions(include_held_out=True)}"
            )
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"Segment.duration: expected a positive number of seconds, got {self.duration}")
        if not math.isfinite(self.turn_deg):
            raise ValueError(f"Segment.turn_deg: expected a finite angle, got {self.turn_deg}")


# Named sequences. The default walks a full circle (the camera sees front, sides and back), then
# twists in place with swinging arms (fast reversals that make a dress swirl and lag). The long one
# (10.2 s: 300 frames at 30 fps, the GPU fitting benchmark's subject) walks the circle, twists through
# a whole turn_and_swing cycle, then walks a quarter turn on.
SEQUENCES: dict[str, tuple[Segment, ...]] = {
    "walk_turn": (Segment("walk", 2.9, 360.0), Segment("turn_and_swing", 2.0)),
    "walk_circle": (Segment("walk", 4.4, 360.0),),
    "walk_turn_long": (Segment("walk", 4.4, 360.0), Segment("turn_and_swing", 4.8), Segment("walk", 1.0, 90.0)),
}


def motion_names() -> tuple[str, ...]:
    """Everything :func:`named_motion` accepts: the sequences above, then the built-in motions that
    are not held out (those are kept for animation tests, out of every training subject)."""
    return (*SEQUENCES, *list_motions())


def named_motion(name: str, body: BodyModel, fps: float, duration: float, blend: float = 0.4) -> Motion:
    """A sequence of :data:`SEQUENCES` or a built-in motion, ``duration`` seconds from its start."""
    if name in SEQUENCES:
        segments = SEQUENCES[name]
    elif name in list_motions():
        segments = (Segment(name, duration),)
    else:
        raise ValueError(f"motion: expected one of {motion_names()}, got {name!r}")
    total = sum(s.duration for s in segments)
    if duration > total + 1e-9:
        raise ValueError(
            f"motion {name!r} lasts {total:.2f} s; asked for {duration:.2f} s (fewer frames or higher fps)"
        )
    return compose(body, segments, fps, blend, duration=duration)


def _smoothstep(x: torch.Tensor) -> torch.Tensor:
    x = x.clamp(0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _turn_share(motion: Motion, step: torch.Tensor, duration: float) -> torch.Tensor:
    """Per second, the share of a segment's turn taken at each sample (``step [T, 3]``: its
    per-frame displacement): in proportion to the distance walked — so a walk that eases in still
    walks a true arc — or, for a motion that stays in place, evenly over its duration."""
    own = torch.arange(int(round(duration * motion.fps)) + 1, dtype=torch.float64) / motion.fps
    distance = float(motion.sample(own.clamp(max=motion.duration))[1][:, [0, 2]].diff(dim=0).norm(dim=1).sum())
    if distance < 0.1:
        return torch.full((step.shape[0],), 1.0 / duration, dtype=torch.float64)
    return step[:, [0, 2]].norm(dim=1) * motion.fps / distance


def compose(
    body: BodyModel, segments: Sequence[Segment], fps: float, blend: float = 0.4, *, duration: float | None = None
) -> Motion:
    """Chain ``segments`` into one motion at ``fps`` (module docstring); float64 on the CPU.

    Args:
        body: the body model whose joints the motion drives.
        segments: what to play, in order.
        fps: frames per second.
        blend: cross-fade seconds between consecutive segments.
        duration: seconds to keep from the start (default: all of it).
    """
    if not segments:
        raise ValueError("segments: expected at least one Segment")
    if not (fps > 0 and blend >= 0):
        raise ValueError(f"fps, blend: expected fps > 0 and blend >= 0, got {fps}, {blend}")
    starts = [0.0]
    for s in segments[:-1]:
        starts.append(starts[-1] + s.duration)
    total = starts[-1] + segments[-1].duration if duration is None else float(duration)
    count = int(math.floor(total * fps + 1e-9)) + 1
    t = torch.arange(count, dtype=torch.float64) / fps
    # Weight of each segment over time: it rises over the `blend` seconds centred on its start and
    # falls as the next one rises, so it integrates to its duration (and its turn is turn_deg). A
    # segment plays from its own beginning when it starts to rise.
    origins = [0.0] + [s - 0.5 * blend for s in starts[1:]]
    rises = [torch.ones_like(t)] + [
        _smoothstep((t - o) / blend) if blend > 0 else (t >= o).double() for o in origins[1:]
    ]
    weights = [rises[k] * (1.0 - rises[k + 1]) if k + 1 < len(rises) else rises[k] for k in range(len(segments))]

    pose = None
    heading_rate = torch.zeros_like(t)
    velocity = torch.zeros(count, 3, dtype=torch.float64)
    height = torch.zeros_like(t)
    for k, (seg, origin, weight) in enumerate(zip(segments, origins, weights, strict=True)):
        local = (t - origin).clamp(min=0.0)
        # One extra frame gives the velocity at the last sampled time.
        span = float(local.max()) + 1.0 / fps
        motion = builtin_motion(seg.motion, body, fps=fps, duration=span).to("cpu", torch.float64)
        poses, transl = motion.sample(local.clamp(max=motion.duration))
        step = motion.sample((local + 1.0 / fps).clamp(max=motion.duration))[1] - transl
        pose = poses if pose is None else slerp(pose, poses, rises[k][:, None].expand(-1, poses.shape[1]))
        heading_rate += weight * math.radians(seg.turn_deg) * _turn_share(motion, step, seg.duration)
        velocity += weight[:, None] * step * fps
        height += weight * transl[:, 1]
    heading = torch.cat([torch.zeros(1, dtype=torch.float64), torch.cumsum(heading_rate[:-1], 0) / fps])
    turn = axis_rotation((0.0, 1.0, 0.0), heading)  # [T, 3, 3]
    world_velocity = (turn @ velocity[:, :, None])[:, :, 0]
    path = torch.cat([torch.zeros(1, 3, dtype=torch.float64), torch.cumsum(world_velocity[:-1], 0) / fps])
    transl = torch.stack([path[:, 0], height, path[:, 2]], -1)
    pose = pose.clone()
    pose[:, 0] = turn @ pose[:, 0]
    name = "+".join(s.motion for s in segments)
    return Motion(
        pose.to(body.device, body.dtype), transl.to(body.device, body.dtype), float(fps), body.joint_names, name
    )
