"""An interactive viewer in the browser (``monocloth view``), built on viser (the ``viewer`` extra).

* :func:`view_avatar`: a fitted avatar posed on a timeline (:mod:`.avatar_view`).
* :func:`view_subject`: a subject's frames, masks, cameras and body poses before a fit (:mod:`.subject_view`).
* :class:`~.live.LiveFit`: the avatar viewer following a fit, fed a snapshot every N steps (:mod:`.live`).

The posing and packing (:mod:`.frames`, :mod:`.splats`, :mod:`.cameras`) import no viser; the
rest import it through :func:`~._viser.require_viser`, which names the extra when it is missing.
In the layering the viewer sits with the CLI: it uses the library and ``monocloth_warp.training``
(evaluation's poses, the trainer's hook), and nothing below it imports the viewer.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from ._viser import INSTALL, require_viser, start_server, stop_server

__all__ = ["INSTALL", "motion_sequences", "require_viser", "start_server", "stop_server", "view_avatar", "view_subject"]


def motion_sequences(body, extra: list[str] = ()) -> dict:
    """``name → Sequence`` factories of the built-in motions and the motion specs ``extra`` (a ``.npz``
    file or ``builtin:NAME``, as ``monocloth animate --motion`` takes them), the ``extra`` ones first."""
    from monocloth_warp.avatar.animate import motion_from_spec
    from monocloth_warp.body import list_motions

    from .frames import Sequence

    def factory(spec: str):
        def make() -> Sequence:
            motion = motion_from_spec(spec, body)
            return Sequence(motion.name, motion.poses, motion.transl, float(motion.fps))

        return make

    names = [*extra, *(f"builtin:{n}" for n in list_motions(include_held_out=True) if f"builtin:{n}" not in extra)]
    return {name: factory(name) for name in names}


def view_avatar(
    avatar_path: str | Path,
    *,
    subject_path: str | Path | None = None,
    motions: list[str] = (),
    host: str = "127.0.0.1",
    port: int = 8080,
    device: str = "cpu",
    max_frames: int | None = None,
    log: Callable[[str], None] = lambda line: None,
):
    """Serve the avatar file ``avatar_path``; returns the :class:`~.avatar_view.AvatarViewer` (its
    ``server`` holds the URL: ``server.get_host()``, ``server.get_port()``; ``close()`` it when done).

    ``subject_path``: the subject it was fitted to (its frames on the timeline, its cameras, the
    video beside our render). ``motions``: motion specs shown first on the timeline.
    """
    require_viser()
    from monocloth_warp.avatar.clothing_transfer import transfer_avatar
    from monocloth_warp.avatar.io import load_avatar, load_body_of
    from monocloth_warp.errors import UserError

    from .avatar_view import AvatarViewer

    avatar, info = load_avatar(avatar_path, device=device)
    body = load_body_of(info, device)
    subject = None
    if subject_path is not None:
        from monocloth_warp.data import load_subject
        from monocloth_warp.training.retarget import subject_for_avatar

        subject = subject_for_avatar(load_subject(subject_path), info["body"]["model"], Path(avatar_path).parent)
    sequences = motion_sequences(body, list(motions))
    for spec in motions:  # a bad --motion is the user's error before the server starts
        sequences[spec]()

    def transfer(path: str):
        """This avatar wearing the garment of the avatar file ``path`` (no posed refit: a preview; ``monocloth
        transfer`` refits it). Its CloSim is the garment's, queried with that fit's window."""
        garment, garment_info = load_avatar(path, device=device)
        if garment_info["body"]["model"] != info["body"]["model"]:
            raise UserError(f"{path}: body model {garment_info['body']['model']!r}, not {info['body']['model']!r}")
        worn, _ = transfer_avatar(garment, avatar)
        keys = ("window_seconds", "closim")
        return worn.eval(), {**info, **{k: garment_info[k] for k in keys}}

    server = start_server(host, port)
    log(f"{Path(avatar_path).name}: {avatar.num_gaussians} Gaussians ({int(avatar.cloth.sum())} cloth)")
    return AvatarViewer(
        server, avatar.eval(), body, info, motions=sequences, subject=subject, transfer=transfer, log=log,
        max_frames=max_frames,
    )  # fmt: skip


def view_subject(
    subject_path: str | Path,
    *,
    host: str = "127.0.0.1",
    port: int = 8080,
    device: str = "cpu",
    log: Callable[[str], None] = lambda line: None,
):
    """Serve a subject folder (any layout ``load_subject`` reads); returns the
    :class:`~.subject_view.SubjectViewer`."""
    require_viser()
    from monocloth_warp.data import load_subject

    from .subject_view import SubjectViewer

    subject = load_subject(subject_path)
    log(f"subject: {subject}")
    return SubjectViewer(start_server(host, port), subject, device=device, log=log)
