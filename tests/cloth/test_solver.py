"""The XPBD cloth solver: draping settles, violent motion stays finite, runs are reproducible."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from proxy_body import NUM_BONES, fast_motion, pose

from monocloth_warp.cloth import ClothSolver, ClothSolverConfig, make_skirt, simulate
from monocloth_warp.cloth.solver import greedy_colouring
from monocloth_warp.kernels import body_signed_distance, lumped_masses


def _solver(garment, body, device, config=None, body_verts=None, targets=None):
    body_verts = body.verts if body_verts is None else body_verts
    targets = garment.verts[garment.pinned] if targets is None else targets
    return ClothSolver(
        garment.verts.to(device),
        garment.faces.to(device),
        body_verts.to(device),
        body.faces.to(device),
        garment.pinned.to(device),
        targets.to(device),
        config,
    )


def _mechanical_energy(solver, masses, gravity=9.81) -> float:
    x, v = solver.positions.double(), solver.velocities.double()
    return float(0.5 * (masses * v.square().sum(1)).sum() + (masses * gravity * x[:, 1]).sum())


def test_draped_skirt_settles_outside_the_body(body, garments, device):
    skirt = garments["skirt"]
    config = ClothSolverConfig()
    solver = _solver(skirt, body, device, config)
    masses = lumped_masses(skirt.faces, skirt.verts.double(), config.density).to(device)
    pins = skirt.verts[skirt.pinned].to(device)
    energies = [_mechanical_energy(solver, masses)]
    for _ in range(6):
        for _ in range(15):
            solver.step(body.verts.to(device), pins)
        energies.append(_mechanical_energy(solver, masses))
    # Kinetic + gravitational energy only goes down (damping, friction, XPBD's own dissipation), up to
    # the small elastic energy the near-inextensible edges store and give back (well under a millijoule).
    assert all(b <= a + 1e-3 for a, b in itertools.pairwise(energies)), energies
    assert energies[-1] < energies[0] - 5e-3, "the flared skirt should fall into folds, releasing energy"
    speeds = solver.velocities.norm(dim=1)
    assert float(speeds.max()) < 0.1, "not settled after 3 s"
    free = torch.ones(skirt.verts.shape[0], dtype=torch.bool)
    free[skirt.pinned] = False
    d = body_signed_distance(solver.positions[free.to(device)], body.verts.to(device), body.faces.to(device))
    assert float(d.min()) > -config.thickness, "settled cloth penetrates the body deeper than the margin"
    assert float((d < 0).double().mean()) == 0.0


def test_pins_follow_their_targets_exactly(body, garments, device):
    skirt = garments["skirt"]
    solver = _solver(skirt, body, device)
    shift = torch.tensor([0.0, 0.0, 0.02])
    for k in range(1, 4):
        targets = (skirt.verts[skirt.pinned] + k * shift).to(device)
        out = solver.step((body.verts + k * shift).to(device), targets)
        torch.testing.assert_close(out[skirt.pinned.to(device)], targets)


def test_fast_motion_stays_finite_and_bounded(body, device):
    skirt = make_skirt(body, spacing=0.08)
    transforms = fast_motion(200)
    bodies = pose(body, transforms)
    targets = skirt.pin_targets(transforms)
    config = ClothSolverConfig(substeps=8)
    frames = simulate(
        skirt.verts.to(device),
        skirt.faces.to(device),
        bodies.to(device),
        body.faces.to(device),
        skirt.pinned.to(device),
        targets.to(device),
        config,
    )
    assert frames.shape == (200, skirt.verts.shape[0], 3)
    assert bool(torch.isfinite(frames).all())
    centre = bodies.mean(dim=1, keepdim=True).to(device)
    assert float((frames - centre).norm(dim=-1).max()) < 1.5, "cloth flew away from the body"
    step = (frames[1:] - frames[:-1]).norm(dim=-1) * config.fps
    assert float(step.max()) <= config.max_speed * 1.5


def test_runs_are_bitwise_reproducible(body, garments, device):
    dress = garments["dress"]
    transforms = fast_motion(12)
    bodies, targets = pose(body, transforms), dress.pin_targets(transforms)
    runs = [
        simulate(
            dress.verts.to(device),
            dress.faces.to(device),
            bodies.to(device),
            body.faces.to(device),
            dress.pinned.to(device),
            targets.to(device),
        )
        for _ in range(2)
    ]
    assert torch.equal(runs[0], runs[1])
    assert float((runs[0][-1] - runs[0][0]).abs().max()) > 1e-3


def test_greedy_colouring_separates_constraints():
    rng = np.random.default_rng(3)
    constraints = rng.integers(0, 40, size=(300, 4))
    order, offsets = greedy_colouring(constraints, 40)
    assert sorted(order.tolist()) == list(range(300))
    for c in range(len(offsets) - 1):
        rows = constraints[order[offsets[c] : offsets[c + 1]]]
        used = [v for row in rows for v in set(row.tolist())]
        assert len(used) == len(set(used)), f"colour {c} has two constraints sharing a vertex"


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("fps", 0.0),
        ("substeps", 0),
        ("iterations", 1.5),
        ("friction", -0.1),
        ("gravity", (0.0, 1.0)),
        ("damping", float("nan")),
    ],
)
def test_config_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=field):
        ClothSolverConfig(**{field: value})


def test_solver_rejects_bad_inputs(body, garments):
    skirt = garments["skirt"]
    good = dict(
        rest_positions=skirt.verts,
        faces=skirt.faces,
        body_verts=body.verts,
        body_faces=body.faces,
        pinned=skirt.pinned,
        pin_targets=skirt.verts[skirt.pinned],
    )
    cases = [
        (dict(pin_targets=skirt.verts[skirt.pinned][:-1]), ValueError, "pin_targets"),
        (dict(pinned=skirt.pinned.float()), TypeError, "pinned"),
        (
            dict(
                pinned=torch.cat([skirt.pinned, skirt.pinned[:1]]),
                pin_targets=skirt.verts[:1].expand(len(skirt.pinned) + 1, 3),
            ),
            ValueError,
            "distinct",
        ),
        (dict(faces=skirt.faces + skirt.verts.shape[0]), ValueError, "faces"),
        (dict(rest_positions=skirt.verts[:, :2]), ValueError, "rest_positions"),
        (dict(body_verts=torch.full_like(body.verts, float("nan"))), ValueError, "body_verts"),
    ]
    for change, error, match in cases:
        with pytest.raises(error, match=match):
            ClothSolver(**{**good, **change})
    solver = ClothSolver(**good)
    with pytest.raises(ValueError, match="body_verts"):
        solver.step(body.verts[:-1], skirt.verts[skirt.pinned])
    identity = torch.eye(4).expand(3, NUM_BONES, 4, 4)
    with pytest.raises(ValueError, match="same T"):
        simulate(
            skirt.verts, skirt.faces, pose(body, identity), body.faces, skirt.pinned, skirt.pin_targets(identity)[:2]
        )
