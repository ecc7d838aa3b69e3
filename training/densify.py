"""Densification and pruning during a fit, as 3D Gaussian Splatting does it, on the avatar's mesh.

A :class:`Densifier` accumulates each Gaussian's screen-space positional gradient (the norm of
``dL/d(projected centre)`` in normalised device units, averaged over the steps it was drawn). Every
``optim.densify.every`` steps inside its window it splits the mesh edges whose two ends average above
``grad_threshold``, highest first, at most one edge per face, until the cap (``max_added`` × the
initial Gaussians) is reached (:func:`monocloth_warp.avatar.densify.split_edges`: the new Gaussians are
template rows, bound to the mesh and skinned like it). Then Gaussians made by a split whose opacity is
below ``prune_opacity`` are merged back into their parents where the mesh around them still is that of
their split (:func:`~monocloth_warp.avatar.densify.collapse_rows`); the body template's own vertices are
never removed (the mesh, and every row's meaning, depend on them). The statistics restart after each
event, and the optimiser keeps every surviving row's Adam moments (zeros for new rows).

Works on the template layer only: new rows would land among a garment mesh's rows
(``model.garment.layer = garment``), a combination the trainer refuses.
"""

from __future__ import annotations

import torch

from monocloth_warp.avatar.densify import (
    ROW_PARAMETERS,
    collapse_rows,
    collapsible,
    independent_edges,
    renumbering,
    split_edges,
)

from .config import DensifyConfig


class Densifier:
    """The statistics and schedule of densification for one avatar of ``initial`` Gaussians."""

    def __init__(self, config: DensifyConfig, initial: int, steps: int, device: torch.device) -> None:
        self.config, self.device = config, device
        self.cap = initial + int(config.max_added * initial)
        self.stop = config.stop or steps
        self.parents = torch.full((initial, 2), -1, dtype=torch.int64, device=device)  # -1: a template vertex
        self.grad = torch.zeros(initial, device=device)
        self.seen = torch.zeros(initial, device=device)

    # ----- statistics ---------------------------------------------------------------------------------

    def watch(self, meta: dict, step: int, width: int, height: int) -> None:
        """Accumulate the gradient of this step's render (``meta`` of
        :func:`~monocloth_warp.kernels.rasterize_gaussians`, one camera) when backward reaches it."""
        means2d = meta["means2d"]
        if step >= self.stop or not means2d.requires_grad:
            return
        visible = (meta["radii"][0] > 0).all(-1)
        half = torch.tensor([width / 2.0, height / 2.0], device=means2d.device, dtype=means2d.dtype)

        def accumulate(grad: torch.Tensor) -> None:
            norm = (grad[0] * half).norm(dim=-1)
            self.grad += torch.where(visible, norm, torch.zeros_like(norm)).to(self.grad.dtype)
            self.seen += visible.to(self.seen.dtype)

        means2d.register_hook(accumulate)

    def mean_gradient(self) -> torch.Tensor:
        """``[N]`` the mean screen-space gradient of each Gaussian since the last event (0 if never drawn)."""
        return self.grad / self.seen.clamp_min(1.0)

    def due(self, step: int) -> bool:
        cfg = self.config
        return cfg.start <= step <= self.stop and step % cfg.every == 0

    # ----- one event ----------------------------------------------------------------------------------

    def densify(self, trainer) -> None:
        """Split, prune, restart the statistics and rebuild ``trainer``'s optimiser (moments kept)."""
        av = trainer.avatar
        before = av.num_gaussians
        drawn = self.mean_gradient()[self.seen > 0]
        spread = drawn.quantile(torch.tensor([0.5, 0.9], device=drawn.device)) if drawn.numel() else drawn.new_zeros(2)
        lrs = {group["name"]: group["lr"] for group in trainer.optimizer.param_groups}
        states = {name: trainer.optimizer.state.get(p) for name, p in trainer._named_parameters()}
        source = torch.arange(before, device=self.device)
        split = self._split(av)
        source = torch.cat([source, torch.full((split,), -1, dtype=torch.int64, device=self.device)])
        keep = self._prune(av)
        source = source[keep]
        trainer.optimizer, trainer.scheduler = trainer._regrown_optimizer(lrs, _remapped(states, source))
        trainer._rest = None
        self.grad = torch.zeros(av.num_gaussians, device=self.device)
        self.seen = torch.zeros(av.num_gaussians, device=self.device)
        trainer.log(
            f"densified at step {trainer.step}: {split} split, {before + split - av.num_gaussians} pruned, "
            f"{av.num_gaussians} Gaussians (mean screen gradient of the drawn ones: median {float(spread[0]):.2e}, "
            f"90th percentile {float(spread[1]):.2e}; threshold {self.config.grad_threshold:.2e})"
        )

    def _split(self, av) -> int:
        room = self.cap - av.num_gaussians
        if room <= 0:
            return 0
        stat = self.mean_gradient()
        edges = av.t_edges
        score = 0.5 * (stat[edges[:, 0]] + stat[edges[:, 1]])
        score = torch.where(score > self.config.grad_threshold, score, torch.full_like(score, -torch.inf))
        chosen = torch.nonzero(independent_edges(av.t_faces, edges, score))[:, 0]
        chosen = chosen[torch.argsort(score[chosen], descending=True, stable=True)][:room]
        parents = split_edges(av, edges[chosen])
        self.parents = torch.cat([self.parents, parents])
        return parents.shape[0]

    def _prune(self, av) -> torch.Tensor:
        """Collapse the prunable rows; returns the old index of every row kept (in order)."""
        n = av.num_gaussians
        everything = torch.arange(n, device=self.device)
        if self.config.prune_opacity <= 0:
            return everything
        made = self.parents[:, 0] >= 0
        leaf = torch.ones(n, dtype=torch.bool, device=self.device)
        leaf[self.parents[made].reshape(-1)] = False  # a parent of a later split stays
        low = made & leaf & (av.opacities().detach() < self.config.prune_opacity)
        # No two neighbours in one event: of each edge with both ends pruned, the later row stays.
        e = av.t_edges
        low[e[low[e[:, 0]] & low[e[:, 1]]].max(1).values] = False
        rows = torch.nonzero(low)[:, 0]
        rows = rows[collapsible(av.t_faces, rows, self.parents[rows])]
        if rows.numel() == 0:
            return everything
        keep = collapse_rows(av, rows, self.parents[rows])
        new_index = renumbering(keep, n)
        parents = self.parents[keep]
        self.parents = torch.where(parents >= 0, new_index[parents.clamp_min(0)], parents)
        return keep

    # ----- checkpoint ---------------------------------------------------------------------------------

    def state(self) -> dict:
        return {"parents": self.parents.cpu(), "grad": self.grad.cpu(), "seen": self.seen.cpu()}

    def load_state(self, state: dict) -> None:
        self.parents, self.grad, self.seen = (state[k].to(self.device) for k in ("parents", "grad", "seen"))


def _remapped(states: dict[str, dict | None], source: torch.Tensor) -> dict[str, dict | None]:
    """The Adam states of the per-row parameters gathered to the rows now there (``source [N']``: the old
    row of each, -1 for a new one, whose moments start at zero); other parameters' states as they were."""
    fresh = source < 0
    out = {}
    for name, state in states.items():
        if name not in ROW_PARAMETERS or not state:
            out[name] = state
            continue
        out[name] = {
            key: value[source.clamp_min(0)].masked_fill(fresh.view(-1, *[1] * (value.dim() - 1)), 0.0)
            if torch.is_tensor(value) and value.dim()
            else value
            for key, value in state.items()
        }
    return out


__all__ = ["Densifier"]
