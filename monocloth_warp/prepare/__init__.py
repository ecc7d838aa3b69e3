"""``monocloth prepare``: a person's own video → a monocloth subject (masks, cameras, body poses, labels,
normal and depth priors).

One module per stage, each replaceable by the user's files:

* :mod:`.decode` — video or frames folder → frames at a working size;
* :mod:`.detect` — MediaPipe Pose (optional dependency): segmentation and 33 landmarks;
* :mod:`.masks` — refined, temporally smoothed person masks (``--masks``);
* :mod:`.camera` — focal length (``--focal``/``--fov``, EXIF, phone default), a still or turning
  camera (``--cameras``);
* :mod:`.bodyfit` — the Anny phenotype and per-frame poses fitted to landmarks and silhouettes (``--poses``);
* :mod:`.cloth` — cloth label maps from a skin colour model and the body's regions (``--labels``);
* :mod:`monocloth_warp.data.geometry_priors` — normal and depth priors from the fitted body and
  the inflated silhouette (``--no-geometry-priors``);
* :mod:`.write` — train/test split, the subject (atomic) and a contact sheet.

:func:`prepare_subject` runs them in order.
"""

from .pipeline import PrepareOptions, prepare_subject

__all__ = ["PrepareOptions", "prepare_subject"]
