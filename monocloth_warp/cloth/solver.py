"""An XPBD cloth solver on plain Warp: stretch, bending, gravity, damping, body contact with friction, pins.

Each frame (``1/fps`` seconds) is split into ``substeps`` small steps (Macklin et al. 2019, "Small
steps in physics simulation"); in each one the solver

1. moves the body surface to its position interpolated between the previous and the new frame and
   refits the body's ``wp.Mesh`` BVH;
2. integrates gravity and damping into the velocities and predicts positions; pinned vertices follow
   their per-frame targets, interpolated the same way (they have zero inverse mass);
3. runs ``iterations`` Gauss–Seidel sweeps of XPBD constraints (Macklin et al. 2016): one distance
   constraint per mesh edge (stretch and shear) and one dihedral-angle constraint per interior edge
   (bending, against the rest angles, with the discrete-shell weights of ``dihedral_bending_energy``).
   Each iteration is a symmetric Gauss–Seidel pass (forward, then backward), which keeps unconverged
   sweeps from pumping energy into a consistent direction (without it a hanging tube starts to twist);
4. projects cloth vertices out of the body to ``thickness`` and applies Coulomb friction against the
   body's own motion at the contact point (position-based friction, Macklin et al. 2014);
5. sets velocities from the position change.

Constraints are graph-coloured once (greedy, in index order) so that no two constraints of a colour
share a vertex: every launch writes each vertex from at most one thread, with no atomics, and the rest
quantities (masses) are summed in a fixed order, so a run is bitwise reproducible (tested on the CPU;
see ``examples/benchmarks/solver_determinism.py`` for CUDA). The solver runs in float32 on the device
of its inputs; its launches are recorded once and replayed, and nothing in a step synchronises with
the host.

Not modelled: cloth self-collision, and contacts deeper than ``query_radius`` inside the body.
"""

import math
from dataclasses import dataclass

import numpy as np
import torch
import warp as wp

from monocloth_warp.kernels import bending_stencils, edges_from_faces, lumped_masses
from monocloth_warp.kernels.bridge import warp_scope
from monocloth_warp.kernels.cloth_rest import dihedral_rest

from . import _xpbd_kernels as xk


@dataclass(frozen=True)
class ClothSolverConfig:
    """Solver settings (SI units). The defaults suit a cotton-like garment with ~1–2 cm edges at 30 fps.

    Attributes:
        fps: frames per second of the body motion the solver is stepped with.
        substeps: XPBD substeps per frame; more makes contact and stiffness better, cost is linear.
        iterations: symmetric Gauss–Seidel passes (a forward and a backward sweep) per substep.
        gravity: m/s² in the project frame (y up).
        density: areal mass density of the fabric, kg/m².
        stretch_compliance: XPBD compliance of each edge's length constraint, m/N (0: inextensible).
        bend_compliance: XPBD compliance of the dihedral angle constraints, 1/(N·m), divided per edge by
            its discrete-shell weight ``3|ē|²/(Ā₁+Ā₂)``; larger is floppier.
        damping: velocity drag, 1/s (air resistance and internal damping in one).
        thickness: clearance kept between cloth vertices and the body surface, m.
        friction: Coulomb friction coefficient against the body.
        query_radius: how far (m) a vertex looks for the body surface; vertices deeper inside the body than
            this are not pushed out.
        max_speed: velocities are clamped to this (m/s), a guard against a bad input frame.
    """

    fps: float = 30.0
    substeps: int = 10
    iterations: int = 1
    gravity: tuple[float, float, float] = (0.0, -9.81, 0.0)
    density: float = 0.15
    stretch_compliance: float = 1.0e-7
    bend_compliance: float = 2.0e3
    damping: float = 0.5
    thickness: float = 0.005
    friction: float = 0.4
    query_radius: float = 0.1
    max_speed: float = 20.0

    def __post_init__(self) -> None:
        for name in ("fps", "density", "query_radius", "max_speed"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"ClothSolverConfig.{name}: expected a finite positive number, got {value!r}")
        for name in ("stretch_compliance", "bend_compliance", "damping", "thickness", "friction"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"ClothSolverConfig.{name}: expected a finite non-negative number, got {value!r}")
        for name in ("substeps", "iterations"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
                raise ValueError(f"ClothSolverConfig.{name}: expected an int >= 1, got {value!r}")
        if len(self.gravity) != 3 or not all(math.isfinite(float(g)) for g in self.gravity):
            raise ValueError(f"ClothSolverConfig.gravity: expected 3 finite numbers, got {self.gravity!r}")

    @property
    def substep_dt(self) -> float:
        return 1.0 / (self.fps * self.substeps)


def greedy_colouring(constraints: np.ndarray, num_verts: int) -> tuple[np.ndarray, np.ndarray]:
    """Colour constraints (rows of vertex indices) so that no two of one colour share a vertex.

    Greedy in index order (deterministic): each constraint takes the lowest colour unused at its vertices.

    Returns:
        ``order [C]`` constraint indices grouped by colour and ``offsets [K+1]``: colour ``k`` is
        ``order[offsets[k]:offsets[k+1]]``.
    """
    used = [0] * num_verts
    colours = np.empty(len(constraints), dtype=np.int64)
    for c, row in enumerate(constraints.tolist()):
        mask = 0
        for v in row:
            mask |= used[v]
        colour = (~mask & (mask + 1)).bit_length() - 1
        bit = 1 << colour
        for v in row:
            used[v] |= bit
        colours[c] = colour
    order = np.argsort(colours, kind="stable")
    counts = np.bincount(colours, minlength=int(colours.max()) + 1 if len(colours) else 0)
    return order, np.concatenate([[0], np.cumsum(counts)])


def _as_points(name: str, t: torch.Tensor, rows: int | None, device: torch.device | None) -> torch.Tensor:
    if not isinstance(t, torch.Tensor) or not t.is_floating_point():
        raise TypeError(f"{name}: expected a floating torch.Tensor, got {type(t).__name__}")
    if t.dim() != 2 or t.shape[1] != 3 or (rows is not None and t.shape[0] != rows):
        want = f"[{rows}, 3]" if rows is not None else "[N, 3]"
        raise ValueError(f"{name}: expected shape {want}, got {list(t.shape)}")
    if device is not None and t.device != device:
        raise ValueError(f"{name}: expected a tensor on {device}, got one on {t.device}")
    return t.detach().to(torch.float32).contiguous()


class ClothSolver:
    """XPBD simulation of one garment against one moving body (see the module docstring).

    Args:
        rest_positions: ``[V, 3]`` rest garment (defines edge lengths, rest angles and masses), on the
            device the solver runs on.
        faces: ``[F, 3]`` int32/int64 garment triangles, consistently oriented, manifold.
        body_verts: ``[Vb, 3]`` the body at the first frame.
        body_faces: ``[Fb, 3]`` outward-oriented body triangles.
        pinned: ``[P]`` indices of garment vertices attached to the body (may be empty).
        pin_targets: ``[P, 3]`` their positions at the first frame.
        config: solver settings.
        positions: ``[V, 3]`` initial positions (default: the rest positions).

    All float inputs may be float32 or float64; the solver state is float32.
    """

    def __init__(
        self,
        rest_positions: torch.Tensor,
        faces: torch.Tensor,
        body_verts: torch.Tensor,
        body_faces: torch.Tensor,
        pinned: torch.Tensor,
        pin_targets: torch.Tensor,
        config: ClothSolverConfig | None = None,
        positions: torch.Tensor | None = None,
    ) -> None:
        self.config = config or ClothSolverConfig()
        rest = _as_points("rest_positions", rest_positions, None, None)
        device = rest.device
        self.device = device
        num_verts = rest.shape[0]
        for name, t in (("faces", faces), ("body_faces", body_faces), ("pinned", pinned)):
            if not isinstance(t, torch.Tensor) or t.dtype not in (torch.int32, torch.int64):
                raise TypeError(f"{name}: expected an int32/int64 torch.Tensor")
            if t.device != device:
                raise ValueError(f"{name}: expected a tensor on {device}, got one on {t.device}")
        if faces.dim() != 2 or faces.shape[1] != 3 or faces.shape[0] == 0:
            raise ValueError(f"faces: expected shape [F, 3] with F >= 1, got {list(faces.shape)}")
        if int(faces.min()) < 0 or int(faces.max()) >= num_verts:
            raise ValueError(f"faces: expected indices in [0, {num_verts}) (vertices of rest_positions)")
        body = _as_points("body_verts", body_verts, None, device)
        if body_faces.dim() != 2 or body_faces.shape[1] != 3 or body_faces.shape[0] == 0:
            raise ValueError(f"body_faces: expected shape [Fb, 3] with Fb >= 1, got {list(body_faces.shape)}")
        if int(body_faces.min()) < 0 or int(body_faces.max()) >= body.shape[0]:
            raise ValueError(f"body_faces: expected indices in [0, {body.shape[0]}) (vertices of body_verts)")
        if pinned.dim() != 1:
            raise ValueError(f"pinned: expected shape [P], got {list(pinned.shape)}")
        if pinned.numel() and (int(pinned.min()) < 0 or int(pinned.max()) >= num_verts):
            raise ValueError(f"pinned: expected indices in [0, {num_verts})")
        if pinned.unique().numel() != pinned.numel():
            raise ValueError("pinned: expected distinct vertex indices")
        targets = _as_points("pin_targets", pin_targets, pinned.numel(), device)
        x0 = rest if positions is None else _as_points("positions", positions, num_verts, device)
        for name, t in (("rest_positions", rest), ("body_verts", body), ("positions", x0), ("pin_targets", targets)):
            if not bool(torch.isfinite(t).all()):
                raise ValueError(f"{name}: expected finite values")

        cfg = self.config
        masses = lumped_masses(faces, rest, cfg.density)
        if bool((masses <= 0).any()):
            raise ValueError(f"faces: {int((masses <= 0).sum())} vertices of rest_positions are in no face")
        inv_mass = 1.0 / masses
        inv_mass[pinned.long()] = 0.0
        edges = edges_from_faces(faces)
        stencils = bending_stencils(faces)
        rest_angle, weight = dihedral_rest(stencils, rest)

        self._x = x0.clone()
        self._x[pinned.long()] = targets
        self._x_prev = self._x.clone()
        self._v = torch.zeros_like(self._x)
        self._inv_mass = inv_mass.contiguous()
        self._pins = pinned.to(torch.int32).contiguous()
        self._pin_start = targets.clone()
        self._pin_end = targets.clone()
        self._edges = edges.to(torch.int32).contiguous()
        self._rest_length = (rest[edges[:, 0]] - rest[edges[:, 1]]).norm(dim=1).contiguous()
        self._stencils = stencils.to(torch.int32).contiguous()
        self._rest_angle = rest_angle.contiguous()
        self._weight = weight.contiguous()
        self._lam_stretch = torch.zeros(edges.shape[0], dtype=torch.float32, device=device)
        self._lam_bend = torch.zeros(stencils.shape[0], dtype=torch.float32, device=device)
        stretch_order, self._stretch_offsets = greedy_colouring(edges.cpu().numpy(), num_verts)
        bend_order, self._bend_offsets = greedy_colouring(stencils.cpu().numpy(), num_verts)
        self._stretch_order = torch.as_tensor(stretch_order, dtype=torch.int32, device=device)
        self._bend_order = torch.as_tensor(bend_order, dtype=torch.int32, device=device)
        self._body_points = body.clone()
        self._body_prev = body.clone()
        self._body_start = body.clone()
        self._body_end = body.clone()
        self._body_faces = body_faces.to(torch.int32).contiguous()
        with warp_scope(device):
            self._mesh = wp.Mesh(
                wp.from_torch(self._body_points, dtype=wp.vec3),
                wp.from_torch(self._body_faces.reshape(-1)),
            )
        self._launches = self._record()

    @property
    def num_colours(self) -> tuple[int, int]:
        """Colours of the stretch and bending constraints (launches per sweep)."""
        return len(self._stretch_offsets) - 1, len(self._bend_offsets) - 1

    @property
    def positions(self) -> torch.Tensor:
        """``[V, 3]`` float32 current positions (a copy)."""
        return self._x.clone()

    @property
    def velocities(self) -> torch.Tensor:
        """``[V, 3]`` float32 current velocities in m/s (a copy)."""
        return self._v.clone()

    def _record(self) -> dict:
        cfg = self.config
        dt = cfg.substep_dt
        arr = {name: wp.from_torch(getattr(self, f"_{name}"), dtype=wp.vec3) for name in ("x", "x_prev", "v")}
        body = {
            name: wp.from_torch(getattr(self, f"_body_{name}"), dtype=wp.vec3)
            for name in ("points", "prev", "start", "end")
        }
        inv_mass = wp.from_torch(self._inv_mass)

        def rec(kernel, dim, inputs):
            return wp.launch(kernel, dim=dim, inputs=inputs, record_cmd=True, record_tape=False)

        with warp_scope(self.device):
            stretch = [
                rec(
                    xk.solve_stretch,
                    int(self._stretch_offsets[c + 1] - self._stretch_offsets[c]),
                    [
                        arr["x"],
                        inv_mass,
                        wp.from_torch(self._edges),
                        wp.from_torch(self._rest_length),
                        wp.from_torch(self._lam_stretch),
                        wp.from_torch(self._stretch_order),
                        int(self._stretch_offsets[c]),
                        cfg.stretch_compliance / dt**2,
                    ],
                )
                for c in range(self.num_colours[0])
            ]
            bend = [
                rec(
                    xk.solve_bend,
                    int(self._bend_offsets[c + 1] - self._bend_offsets[c]),
                    [
                        arr["x"],
                        inv_mass,
                        wp.from_torch(self._stencils),
                        wp.from_torch(self._rest_angle),
                        wp.from_torch(self._weight),
                        wp.from_torch(self._lam_bend),
                        wp.from_torch(self._bend_order),
                        int(self._bend_offsets[c]),
                        cfg.bend_compliance / dt**2,
                    ],
                )
                for c in range(self.num_colours[1])
            ]
            return {
                "predict": rec(
                    xk.predict,
                    self._x.shape[0],
                    [
                        arr["x"],
                        arr["x_prev"],
                        arr["v"],
                        inv_mass,
                        wp.vec3(*cfg.gravity),
                        dt,
                        math.exp(-cfg.damping * dt),
                        cfg.max_speed,
                    ],
                ),
                "pins": rec(
                    xk.drive_pins,
                    self._pins.shape[0],
                    [
                        arr["x"],
                        wp.from_torch(self._pins),
                        wp.from_torch(self._pin_start, dtype=wp.vec3),
                        wp.from_torch(self._pin_end, dtype=wp.vec3),
                        0.0,
                    ],
                ),
                "body": rec(
                    xk.advance_body,
                    self._body_points.shape[0],
                    [body["points"], body["prev"], body["start"], body["end"], 0.0],
                ),
                # One symmetric Gauss–Seidel pass: forward, then backward. A one-way order biases
                # unconverged sweeps the same way every time (a hanging tube starts to twist), and a
                # direction that alternated between substeps would leave each substep in a different
                # half-solved state, which turns into jitter.
                "sweep": stretch + bend + bend[::-1] + stretch[::-1],
                "collide": rec(
                    xk.collide,
                    self._x.shape[0],
                    [
                        arr["x"],
                        arr["x_prev"],
                        inv_mass,
                        self._mesh.id,
                        body["points"],
                        body["prev"],
                        wp.from_torch(self._body_faces),
                        cfg.thickness,
                        cfg.friction,
                        cfg.query_radius,
                    ],
                ),
                "velocity": rec(xk.update_velocity, self._x.shape[0], [arr["x"], arr["x_prev"], arr["v"], 1.0 / dt]),
            }

    def step(self, body_verts: torch.Tensor, pin_targets: torch.Tensor) -> torch.Tensor:
        """Advance one frame to the given body and pin positions; returns the new ``[V, 3]`` positions (a copy).

        Args:
            body_verts: ``[Vb, 3]`` the body at the end of the frame.
            pin_targets: ``[P, 3]`` the pinned vertices' positions at the end of the frame.
        """
        body = _as_points("body_verts", body_verts, self._body_points.shape[0], self.device)
        targets = _as_points("pin_targets", pin_targets, self._pins.shape[0], self.device)
        self._body_start.copy_(self._body_end)
        self._body_end.copy_(body)
        self._pin_start.copy_(self._pin_end)
        self._pin_end.copy_(targets)
        launches = self._launches
        substeps = self.config.substeps
        with warp_scope(self.device):
            for s in range(substeps):
                alpha = (s + 1) / substeps
                launches["body"].set_param_at_index(4, alpha)
                launches["body"].launch()
                self._mesh.refit()
                launches["predict"].launch()
                if self._pins.shape[0]:
                    launches["pins"].set_param_at_index(4, alpha)
                    launches["pins"].launch()
                self._lam_stretch.zero_()
                self._lam_bend.zero_()
                for _ in range(self.config.iterations):
                    for cmd in launches["sweep"]:
                        cmd.launch()
                launches["collide"].launch()
                launches["velocity"].launch()
        return self._x.clone()


def simulate(
    rest_positions: torch.Tensor,
    faces: torch.Tensor,
    body_frames: torch.Tensor,
    body_faces: torch.Tensor,
    pinned: torch.Tensor,
    pin_targets: torch.Tensor,
    config: ClothSolverConfig | None = None,
    positions: torch.Tensor | None = None,
) -> torch.Tensor:
    """Simulate a garment over a body motion.

    Args:
        rest_positions, faces, body_faces, pinned, config, positions: as for :class:`ClothSolver`.
        body_frames: ``[T, Vb, 3]`` the body at each frame (frame 0 is the initial state).
        pin_targets: ``[T, P, 3]`` pinned-vertex targets at each frame.

    Returns:
        ``[T, V, 3]`` float32 garment positions; frame 0 is the initial state (pins moved to their targets).
    """
    if body_frames.dim() != 3 or pin_targets.dim() != 3 or body_frames.shape[0] != pin_targets.shape[0]:
        raise ValueError(
            f"body_frames, pin_targets: expected [T, Vb, 3] and [T, P, 3] with the same T, "
            f"got {list(body_frames.shape)} and {list(pin_targets.shape)}"
        )
    solver = ClothSolver(rest_positions, faces, body_frames[0], body_faces, pinned, pin_targets[0], config, positions)
    frames = [solver.positions]
    for t in range(1, body_frames.shape[0]):
        frames.append(solver.step(body_frames[t], pin_targets[t]))
    return torch.stack(frames)


__all__ = ["ClothSolver", "ClothSolverConfig", "greedy_colouring", "simulate"]
