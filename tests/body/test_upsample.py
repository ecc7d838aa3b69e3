"""Midpoint subdivision: geometry as trimesh's, step counts, weights and labels carried over."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from monocloth_warp.body import upsample
from monocloth_warp.body.parts import BODY, FACE, LEFT_HAND


def _icosphere():
    mesh = trimesh.creation.icosphere(subdivisions=1)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces, dtype=np.int64)


def test_midpoint_step_matches_trimesh():
    verts, faces = _icosphere()
    new_faces, parents = upsample.midpoint_step(faces, len(verts))
    new_verts = np.concatenate([verts, verts[parents].mean(1)])
    ref_verts, ref_faces = trimesh.remesh.subdivide(verts, faces)
    assert len(new_verts) == len(ref_verts) and len(new_faces) == len(ref_faces)

    def triangles(v, f):  # faces as sets of corner positions, order-free
        return sorted(tuple(sorted(map(tuple, np.round(v[t], 9)))) for t in f)

    assert triangles(new_verts, new_faces) == triangles(ref_verts, ref_faces)
    normals = np.cross(
        new_verts[new_faces[:, 1]] - new_verts[new_faces[:, 0]], new_verts[new_faces[:, 2]] - new_verts[new_faces[:, 0]]
    )
    centres = new_verts[new_faces].mean(1)
    assert bool(((normals * centres).sum(1) > 0).all())  # winding kept: normals point out of the sphere


@pytest.mark.parametrize("target,steps", [(0, 0), (42, 0), (100, 0), (110, 1), (162, 1), (400, 1), (410, 2), (2000, 3)])
def test_steps_for(target, steps):
    verts, faces = _icosphere()  # 42 vertices → 162 → 642 → 2562; the closest count wins
    assert upsample.steps_for(len(verts), faces, target) == steps


def test_subdivision_operator_and_labels():
    verts, faces = _icosphere()
    labels = np.full(len(verts), BODY)
    labels[verts[:, 2] > 0.5] = FACE
    labels[verts[:, 0] > 0.8] = LEFT_HAND
    sub = upsample.subdivide(faces, len(verts), labels, steps=2)
    ref_verts, ref_faces = trimesh.remesh.subdivide(*trimesh.remesh.subdivide(verts, faces))
    assert sub.operator.shape == (len(ref_verts), len(verts))
    np.testing.assert_allclose(np.asarray(sub.operator.sum(1)).ravel(), 1.0)
    up = sub.operator @ verts
    assert len(sub.faces) == len(ref_faces) == 16 * len(faces)
    np.testing.assert_array_equal(sub.part_labels[: len(verts)], labels)
    # A new vertex is FACE only if both ends of its parent edge are (a subdivided edge of FACE vertices).
    for label in (FACE, LEFT_HAND):
        inside = sub.part_labels == label
        assert inside.sum() > (labels == label).sum()
        z_or_x = up[:, 2] if label == FACE else up[:, 0]
        assert z_or_x[inside].min() > (0.5 if label == FACE else 0.8) * 0.8
    again = upsample.subdivide(faces, len(verts), labels, steps=2)
    np.testing.assert_array_equal(again.faces, sub.faces)  # deterministic
    np.testing.assert_array_equal(again.part_labels, sub.part_labels)


def test_carry_weights_top_k():
    verts, faces = _icosphere()
    rng = np.random.default_rng(0)
    num_joints, k = 12, 3
    indices = np.stack([rng.choice(num_joints, k, replace=False) for _ in verts])
    weights = rng.random((len(verts), k))
    weights /= weights.sum(1, keepdims=True)
    sub = upsample.subdivide(faces, len(verts), np.zeros(len(verts), np.int64), steps=1)
    up_indices, up_weights = upsample.carry_weights(sub.operator, indices, weights, num_joints, k)
    assert up_indices.shape == up_weights.shape == (sub.operator.shape[0], k)
    np.testing.assert_allclose(up_weights.sum(1), 1.0)
    assert bool((np.diff(up_weights, axis=1) <= 1e-12).all())  # sorted, largest first
    # Base vertices keep their own weights exactly (top-k of k).
    dense = np.zeros((len(verts), num_joints))
    np.put_along_axis(dense, indices, weights, axis=1)
    got = np.zeros_like(dense)
    np.put_along_axis(got, up_indices[: len(verts)], up_weights[: len(verts)], axis=1)
    np.testing.assert_allclose(got, dense, atol=1e-12)
    # A midpoint keeps the k largest of its parents' averaged weights, renormalised.
    _, parents = upsample.midpoint_step(faces, len(verts))
    average = 0.5 * (dense[parents[:, 0]] + dense[parents[:, 1]])
    top = np.sort(average, axis=1)[:, ::-1][:, :k]
    np.testing.assert_allclose(up_weights[len(verts) :], top / top.sum(1, keepdims=True), atol=1e-12)
