"""Subjects: the documented on-disk format and loaders for public datasets.

* :func:`load_subject` reads any supported layout (monocloth, NeuMan, PeopleSnapshot, X-Humans, a
  folder of frames) into one :class:`Subject`, validating everything and raising one
  :class:`SubjectError` that lists every problem by file and field.
* :func:`write_subject` / :class:`SubjectWriter` write the monocloth format atomically
  (``docs/subject_format.md``).
* ``cameras``: pinhole intrinsics, ``look_at`` and camera paths in the project's convention;
  :func:`contact_sheet` tiles a subject into one picture.
* ``poses``: :func:`~.poses.body_poses`, a subject's poses in a body model's form (the fit, the
  evaluation and the viewer read them so; not imported here, it loads the body package).

Synthetic subjects (the default subject, the studio that renders them) are :mod:`monocloth_warp.synth`.

Importing this package is cheap: Warp kernels compile on first use.
"""

from .cameras import (
    CameraPath,
    camera_center,
    camera_path,
    intrinsics_from_focal,
    intrinsics_from_fov,
    look_at,
    novel_view_cameras,
)
from .contact_sheet import contact_sheet
from .errors import Problem, SubjectError
from .load import FORMATS, detect_format, load_subject
from .monocloth_writer import SubjectWriter, write_subject
from .priors import PARSING_PRESETS, Priors
from .subject import DEFAULT_CLOTH_CLASSES, DEFAULT_LABEL_MAP, Body, Frame, MeshSequence, Subject, Views

__all__ = [
    "DEFAULT_CLOTH_CLASSES",
    "DEFAULT_LABEL_MAP",
    "FORMATS",
    "PARSING_PRESETS",
    "Body",
    "CameraPath",
    "Frame",
    "MeshSequence",
    "Priors",
    "Problem",
    "Subject",
    "SubjectError",
    "SubjectWriter",
    "Views",
    "camera_center",
    "camera_path",
    "contact_sheet",
    "detect_format",
    "intrinsics_from_focal",
    "intrinsics_from_fov",
    "load_subject",
    "look_at",
    "novel_view_cameras",
    "write_subject",
]
