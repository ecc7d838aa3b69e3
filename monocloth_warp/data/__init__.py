"""Subjects: the documented on-disk format, loaders for public datasets, and synthetic subjects.

* :func:`load_subject` reads any supported layout (monocloth, NeuMan, PeopleSnapshot, X-Humans, a
  folder of frames) into one :class:`Subject`, validating everything and raising one
  :class:`SubjectError` that lists every problem by file and field.
* :func:`write_subject` / :class:`SubjectWriter` write the monocloth format atomically
  (``docs/subject_format.md``).
* :func:`synthesize_subject` renders moving textured meshes with the independent ray caster
  (:class:`RayCaster`) into a subject with full ground truth; ``cameras`` and ``textures`` help
  build the scene; :func:`contact_sheet` tiles a subject into one picture.
* :func:`make_default_subject` generates (and caches) the embedded default subject: an Anny body
  in a dress simulated by the cloth solver, walking a circle and twisting
  (:class:`DefaultSubjectConfig` for variants, :func:`subject_preset` for the named subjects of the
  suite; ``monocloth synth`` on the command line).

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
from .default_subject import (
    SUBJECT_PRESETS,
    DefaultSubjectConfig,
    default_subject_path,
    make_default_subject,
    subject_preset,
)
from .errors import Problem, SubjectError
from .load import FORMATS, detect_format, load_subject
from .monocloth_writer import SubjectWriter, write_subject
from .priors import PARSING_PRESETS, Priors
from .raycast import RayCaster, RenderMesh, RenderOutput, Shading
from .subject import DEFAULT_CLOTH_CLASSES, DEFAULT_LABEL_MAP, Body, Frame, MeshSequence, Subject, Views
from .synth import SynthConfig, SynthMesh, held_out_frames, synthesize_subject

__all__ = [
    "DEFAULT_CLOTH_CLASSES",
    "DEFAULT_LABEL_MAP",
    "FORMATS",
    "PARSING_PRESETS",
    "SUBJECT_PRESETS",
    "Body",
    "CameraPath",
    "DefaultSubjectConfig",
    "Frame",
    "MeshSequence",
    "Priors",
    "Problem",
    "RayCaster",
    "RenderMesh",
    "RenderOutput",
    "Shading",
    "Subject",
    "SubjectError",
    "SubjectWriter",
    "SynthConfig",
    "SynthMesh",
    "Views",
    "camera_center",
    "camera_path",
    "contact_sheet",
    "default_subject_path",
    "detect_format",
    "held_out_frames",
    "intrinsics_from_focal",
    "intrinsics_from_fov",
    "load_subject",
    "look_at",
    "make_default_subject",
    "novel_view_cameras",
    "subject_preset",
    "synthesize_subject",
    "write_subject",
]
