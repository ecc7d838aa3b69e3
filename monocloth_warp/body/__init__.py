"""Body models for the avatar: Anny (default, embedded), SMPL and SMPL-X (from the user's files).

    from monocloth_warp.body import load_body_model
    body = load_body_model("anny")                       # or load_body_model("smpl" | "smplx", model_path=...)
    bone_transforms, verts = body.forward(pose, shape, transl)
    body.upsampled.verts, body.upsampled.edges           # ~50k-vertex template for the Gaussians + GCN

Conventions (every loader and backend):

* World frame: y up, the canonical body facing +z, x toward the body's left; metres.
* Pose: ``[B, J, 3, 3]`` per-joint rotations relative to the backend's rest pose, in the parent's
  rest-aligned frame (SMPL's convention), ``pose[:, 0]`` the root orientation; plus ``transl [B, 3]``
  (:mod:`~monocloth_warp.body.kinematics`).
* Templates are in the canonical pose (a "star" by default, :mod:`~monocloth_warp.body.canonical`);
  ``bone_transforms`` map canonical → posed.
* Part labels: :data:`~monocloth_warp.body.parts.PART_NAMES` (body, face, left hand, right hand).
* Motions: :mod:`~monocloth_warp.body.motion` (files, slerp resampling) and
  :mod:`~monocloth_warp.body.builtin_motions` (walk, turn_and_swing; held out: jumping_jacks).
* Pose refinement: :mod:`~monocloth_warp.body.refine` (per-frame corrections of noisy estimates,
  test-time pose fitting of held-out frames).
* SMPL / SMPL-X poses on another backend (Anny): :mod:`~monocloth_warp.body.retarget`.
"""

from .base import BodyModel, BodyOutput, ShapeSpace, Template
from .builtin_motions import builtin_motion, list_motions
from .canonical import CanonicalPose
from .kinematics import rotation_6d, slerp
from .loader import TemplateOptions, load_body_model
from .motion import Motion, load_motion
from .parts import BODY, FACE, LEFT_HAND, PART_NAMES, RIGHT_HAND
from .refine import FittedPoses, PoseCorrections, PoseFitConfig, fit_poses
from .retarget import SmplRetarget
from .rig import BODY_JOINTS, BodyData

__all__ = [
    "BODY",
    "BODY_JOINTS",
    "FACE",
    "LEFT_HAND",
    "PART_NAMES",
    "RIGHT_HAND",
    "BodyData",
    "BodyModel",
    "BodyOutput",
    "CanonicalPose",
    "FittedPoses",
    "Motion",
    "PoseCorrections",
    "PoseFitConfig",
    "ShapeSpace",
    "SmplRetarget",
    "Template",
    "TemplateOptions",
    "builtin_motion",
    "fit_poses",
    "list_motions",
    "load_body_model",
    "load_motion",
    "rotation_6d",
    "slerp",
]
