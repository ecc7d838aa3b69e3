"""Per-vertex part labels (body, face, left hand, right hand) and the rules shared by every backend.

Each backend finds its head and hand regions its own way (Anny: its UV part map; SMPL-X: the
user's FLAME/MANO correspondence files, else its skinning weights). Two rules are common:

* The **face** is the front of the head: the head vertices seen from the centre of the head's
  bounding box within a cone of half-angle :data:`FACE_HALF_ANGLE_DEG` around the facing direction
  (+z in the rest pose). It spans forehead to chin and cheek to cheek, and leaves the scalp, ears
  and neck to the body, where hair and collars belong.
* A **hand** or **head** region derived from skinning weights is the set of vertices whose weights
  on that region's bones sum to more than one half.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

BODY, FACE, LEFT_HAND, RIGHT_HAND = 0, 1, 2, 3
PART_NAMES = ("body", "face", "left_hand", "right_hand")

# Chosen on Anny's head (renders checked by eye): 65° reaches the forehead and the chin without the
# ears or the front of the neck.
FACE_HALF_ANGLE_DEG = 65.0


def front_of_head(rest_verts: np.ndarray, head: np.ndarray, half_angle_deg: float = FACE_HALF_ANGLE_DEG) -> np.ndarray:
    """The face: head vertices within a cone around +z from the centre of the head's bounding box.

    Args:
        rest_verts: ``[V, 3]`` rest-pose vertices in the world frame (y up, facing +z).
        head: ``[V]`` bool, the head region.

    Returns:
        ``[V]`` bool.
    """
    if not head.any():
        raise ValueError("head: the head region is empty, so no face can be labelled")
    pts = rest_verts[head]
    centre = 0.5 * (pts.min(0) + pts.max(0))
    offset = rest_verts - centre
    distance = np.linalg.norm(offset, axis=1)
    cos = np.divide(offset[:, 2], distance, out=np.zeros_like(distance), where=distance > 0)
    return head & (cos > np.cos(np.radians(half_angle_deg)))


def region_from_weights(
    skin_indices: np.ndarray, skin_weights: np.ndarray, joint_names: Sequence[str], region: Iterable[str]
) -> np.ndarray:
    """Vertices whose skinning weights on the bones named in ``region`` sum to more than one half."""
    wanted = set(region)
    unknown = wanted - set(joint_names)
    if unknown:
        raise ValueError(f"region: unknown joint names {sorted(unknown)}")
    members = np.array([name in wanted for name in joint_names])
    return (skin_weights * members[skin_indices]).sum(1) > 0.5


def compose_labels(num_verts: int, face: np.ndarray, left_hand: np.ndarray, right_hand: np.ndarray) -> np.ndarray:
    """``[V] int64`` labels from the three region masks (everything else is body)."""
    overlap = (face & left_hand) | (face & right_hand) | (left_hand & right_hand)
    if overlap.any():
        raise ValueError(f"part labels: {int(overlap.sum())} vertices fall in two of face / left hand / right hand")
    labels = np.full(num_verts, BODY, dtype=np.int64)
    labels[face], labels[left_hand], labels[right_hand] = FACE, LEFT_HAND, RIGHT_HAND
    return labels


def vertex_mask_from_faces(faces: np.ndarray, face_mask: np.ndarray, num_verts: int) -> np.ndarray:
    """Vertices touched by the selected faces, ``[V]`` bool."""
    mask = np.zeros(num_verts, dtype=bool)
    mask[faces[face_mask].reshape(-1)] = True
    return mask
