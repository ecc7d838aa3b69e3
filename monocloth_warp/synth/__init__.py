"""The synthetic-video studio: subjects with full ground truth, rendered from moving meshes.

* :func:`synthesize_subject` (:mod:`.scene`) renders moving textured meshes with the independent ray
  caster (:class:`~monocloth_warp.kernels.raycast.RayCaster`) into a subject in the monocloth format.
* :func:`make_default_subject` (:mod:`.default_subject`) generates (and caches) the embedded default
  subject: an Anny body in a dress simulated by the cloth solver (:mod:`monocloth_warp.cloth`),
  walking a circle and twisting (:class:`DefaultSubjectConfig` for variants, :func:`subject_preset`
  for the named subjects of the suite; ``monocloth synth`` on the command line).
* Its pieces: :mod:`.choreography` (named motions), :mod:`.anny_appearance`, :mod:`.textures`,
  :mod:`.dressing` and :mod:`.outfit` (skin, fabrics, painted clothes), :mod:`.shapes` (test
  meshes), :mod:`.preview` (PNG strips of simulated garments).

The studio writes subjects and reads nothing back: :mod:`monocloth_warp.data` loads what it writes
and never imports it. Importing this package is cheap: Warp kernels compile on first use.
"""

from .default_subject import (
    SUBJECT_PRESETS,
    DefaultSubjectConfig,
    default_subject_path,
    make_default_subject,
    subject_preset,
)
from .scene import SynthConfig, SynthMesh, held_out_frames, synthesize_subject

__all__ = [
    "SUBJECT_PRESETS",
    "DefaultSubjectConfig",
    "SynthConfig",
    "SynthMesh",
    "default_subject_path",
    "held_out_frames",
    "make_default_subject",
    "subject_preset",
    "synthesize_subject",
]
