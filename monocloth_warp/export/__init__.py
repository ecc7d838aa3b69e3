"""Export to the formats other tools read: 3DGS ``.ply``, meshes, videos.

* gaussian_ply — :func:`write_gaussian_ply` / :func:`read_gaussian_ply`, the standard (Inria) layout
* mesh — :func:`write_mesh` (``.ply``/``.obj`` through trimesh, vertex colours optional) and
  :func:`submesh` (the part of a mesh on a vertex subset, e.g. the cloth)
* avatar — a fitted avatar's frames (canonical, posed): the 3DGS ``.ply`` and its cloth, body and
  body-model meshes (:func:`monocloth_warp.export.avatar.write_frame`; import it from there: it
  needs the avatar package)
* video — :func:`write_video` (H.264 mp4 through imageio-ffmpeg, optional PNG frames, progress bar)
  and :func:`read_video`

Every writer is atomic: the file appears complete or not at all. Orbit and turntable camera paths
for videos come from :mod:`monocloth_warp.data.cameras`: ``camera_path(CameraPath("orbit", distance=…,
height=…), centre.expand(n, 3), width, height)`` circles a fixed point in ``n`` evenly spaced steps.
"""

from .gaussian_ply import Gaussians, property_names, read_gaussian_ply, rgb_to_sh, write_gaussian_ply
from .mesh import submesh, write_mesh
from .video import read_video, to_uint8_frame, write_video

__all__ = [
    "Gaussians",
    "property_names",
    "read_gaussian_ply",
    "read_video",
    "rgb_to_sh",
    "submesh",
    "to_uint8_frame",
    "write_gaussian_ply",
    "write_mesh",
    "write_video",
]
