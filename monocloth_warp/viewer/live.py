"""The avatar viewer following a fit (``monocloth fit … --viewer``), as nerfstudio's viewer does.

:class:`LiveFit` is the trainer's ``on_step`` hook (:meth:`~monocloth_warp.training.trainer.Trainer.fit`):
every ``every`` steps it copies the avatar's file dictionary (its tensors cloned, a few
milliseconds; the trainer leaves the hook's time out of its own) and hands it over. A viewer thread
takes the newest snapshot (older ones it has not reached are dropped), rebuilds an avatar from it
and puts it on the viewer's timeline of the subject's frames, where the cache re-poses the frame on
screen first. Posing and rendering run on that thread and the cache's, never on the training step.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import torch

from ._viser import require_viser, start_server, stop_server


def cloned(value: Any) -> Any:
    """``value`` with every tensor in it (nested dicts, lists, tuples) detached and copied."""
    if isinstance(value, torch.Tensor):
        return value.detach().clone()
    if isinstance(value, dict):
        return {k: cloned(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(cloned(v) for v in value)
    return value


class LiveFit:
    """A viewer on ``host:port`` fed a snapshot of the fit every ``every`` steps (and at step 1)."""

    def __init__(
        self, every: int = 10, host: str = "127.0.0.1", port: int = 8080, log: Callable[[str], None] = print
    ) -> None:
        if every < 1:
            raise ValueError(f"every: expected at least 1 step, got {every}")
        require_viser()
        self.every, self.log = every, log
        self.server = start_server(host, port)
        self.gui_step = self.server.gui.add_markdown("fit: starting …")
        self.viewer = None
        self.shown_step = 0  # the step of the snapshot on screen
        self.errors: list[BaseException] = []
        self._cond = threading.Condition()
        self._latest: tuple[int, dict, object, object] | None = None
        self._stopped = False
        self._thread = threading.Thread(target=self._work, name="monocloth-viewer-live", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.server.get_port()}"

    def __call__(self, trainer) -> None:
        """The hook: a snapshot of ``trainer``'s avatar when the step is due."""
        if trainer.step != 1 and trainer.step % self.every:
            return
        snapshot = cloned(trainer.avatar_data())
        with self._cond:
            self._latest = (trainer.step, snapshot, trainer.subject, trainer.body)
            self._cond.notify_all()

    def wait_shown(self, step: int, timeout: float | None = None) -> bool:
        """Wait until the snapshot of ``step`` (or a later one) is on the viewer's timeline."""
        with self._cond:
            return self._cond.wait_for(lambda: self.shown_step >= step or bool(self.errors), timeout)

    def _work(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._stopped or self._latest is not None)
                if self._stopped:
                    return
                (step, snapshot, subject, body), self._latest = self._latest, None
            try:
                self._show(step, snapshot, subject, body)
            except Exception as err:  # shown in the GUI and the log; the fit goes on
                self.errors.append(err)
                self.log(f"viewer: {type(err).__name__}: {err}")
                self.gui_step.content = f"**viewer error at step {step}:** {err}"
            with self._cond:
                self.shown_step = max(self.shown_step, step)
                self._cond.notify_all()

    def _show(self, step: int, snapshot: dict, subject, body) -> None:
        from monocloth_warp.avatar.io import avatar_from_data

        from .avatar_view import AvatarViewer

        avatar, info = avatar_from_data(snapshot, body.device, source=f"the fit's step {step}")
        avatar.eval()
        if self.viewer is None:
            self.viewer = AvatarViewer(self.server, avatar, body, info, motions={}, subject=subject, log=self.log)
        else:
            self.viewer.set_avatar(avatar, info)
        self.gui_step.content = (
            f"fit: step **{step}** ({avatar.num_gaussians} Gaussians, {int(avatar.cloth.sum())} cloth)"
        )

    def close(self) -> None:
        with self._cond:
            self._stopped = True
            self._cond.notify_all()
        self._thread.join(timeout=60)
        if self.viewer is not None:
            self.viewer.close()
        stop_server(self.server)
