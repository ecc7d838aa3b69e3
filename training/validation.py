"""Model selection on validation frames: a few training frames held back, the best state kept.

Longer fits generalise worse (the ``default`` preset's notes in :mod:`.config`), so a fit can hold
back ``optim.validation_frames`` of its training frames (:func:`hold_back`): their images never
enter the fit, and every ``optim.validate_every`` steps once the cloth set is fixed the trainer
renders them exactly as evaluation renders held-out frames
(:func:`~monocloth_warp.evaluation.protocol.validation_psnr`: stored poses, the pose window, white
background, PSNR over the person's pixels). :class:`Selection` keeps the validation history and the
best state in memory (avatar and pose corrections); the fit ends with that state, and stops early
after ``optim.early_stopping_patience`` validations without a gain (0: never).

The test frames are never touched: selection on them would leak the benchmark into the fit.
"""

from __future__ import annotations

from typing import Any

import torch

from monocloth_warp.errors import UserError

SELECTION_FILE = "selection.json"


def hold_back(train: torch.Tensor, count: int) -> torch.Tensor:
    """The ``count`` frames of the training split ``train`` (int64 ``[T]``) held back for validation,
    int64 ``[count]`` in time order: spread evenly over the split's time order, at positions
    ``⌊k·T / (count + 1)⌋`` for ``k = 1 … count``, so never its first or last frame (a window there
    has a neighbour on one side only) and the same frames every run.

    Raises :class:`UserError` unless the fit keeps more training frames than it holds back
    (``count ≤ (T − 1) // 2``).
    """
    train = train.sort().values
    if count == 0:
        return train[:0]
    most = (len(train) - 1) // 2
    if count > most:
        raise UserError(
            f"optim.validation_frames: expected at most {most} for a subject with {len(train)} training frames "
            f"(the fit keeps more training frames than it holds back), got {count}"
        )
    positions = torch.arange(1, count + 1) * len(train) // (count + 1)
    return train[positions]


def _copy(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {key: value.detach().clone() for key, value in state.items()}


class Selection:
    """The validation history of one fit and its best state so far.

    Args:
        frames: the held-back frames, int64 ``[V]`` (CPU; none: selection off).
        patience: validations without a gain before :attr:`stopped` is set (0: never).

    Attributes:
        history: ``{"step", "val_psnr"}`` per validation (``val_psnr`` None when no frame had a finite one).
        best: ``{"step", "val_psnr", "avatar", "corrections"}`` (state dicts, copies) of the best
            validation, or None before the first.
        stopped: the step the fit stopped early at, or None.
    """

    def __init__(self, frames: torch.Tensor, patience: int) -> None:
        self.frames, self.patience = frames, patience
        self.history: list[dict[str, Any]] = []
        self.best: dict[str, Any] | None = None
        self.stopped: int | None = None

    @property
    def enabled(self) -> bool:
        return self.frames.numel() > 0

    @property
    def since_best(self) -> int:
        """Validations after the best one (all of them before any is best)."""
        best = -1 if self.best is None else self.best["step"]
        return sum(row["step"] > best for row in self.history)

    def record(self, step: int, value: float | None, avatar: torch.nn.Module, corrections: torch.nn.Module) -> None:
        """One validation's PSNR at ``step``; a new best copies the avatar's and the corrections' state."""
        self.history.append({"step": step, "val_psnr": value})
        if value is not None and (self.best is None or value > self.best["val_psnr"]):
            self.best = {
                "step": step,
                "val_psnr": value,
                "avatar": _copy(avatar.state_dict()),
                "corrections": _copy(corrections.state_dict()),
            }
        if self.patience and self.since_best >= self.patience:
            self.stopped = step

    def restore(self, avatar: torch.nn.Module, corrections: torch.nn.Module) -> bool:
        """Load the best state into ``avatar`` and ``corrections``; False when there is none.

        The best state is from after the decomposition, as is the avatar it goes back into; after a
        later densification its rows are fewer, and the avatar's loading resizes them back (so the
        parameters may be new tensors: an optimiser over the old ones no longer applies).
        """
        if self.best is None:
            return False
        avatar.load_state_dict(self.best["avatar"])
        corrections.load_state_dict(self.best["corrections"])
        return True

    def state(self) -> dict[str, Any]:
        """What a checkpoint holds (the best state's tensors as they are; the checkpoint copies them)."""
        return {"history": self.history, "best": self.best, "stopped": self.stopped}

    def load(self, state: dict[str, Any] | None) -> None:
        """Inverse of :meth:`state` (None: a checkpoint from before model selection, nothing validated)."""
        state = state or {"history": [], "best": None, "stopped": None}
        self.history, self.best, self.stopped = list(state["history"]), state["best"], state["stopped"]

    def summary(self, names: list[str] | None = None) -> dict[str, Any]:
        """The JSON record of the selection (``selection.json``, ``metrics.json["selection"]``);
        ``names``: the subject's frame names, to name the held-back frames."""
        frames = self.frames.tolist()
        return {
            "frames": frames,
            "frame_names": None if names is None else [names[i] for i in frames],
            "kept_step": None if self.best is None else self.best["step"],
            "kept_val_psnr": None if self.best is None else self.best["val_psnr"],
            "stopped_early_at": self.stopped,
            "history": self.history,
        }
