"""Stage 5, body: an Anny phenotype and per-frame poses fitted to the landmarks and the silhouettes.

The unknowns, over the whole sequence at once: the phenotype (six values in [0, 1], through a
sigmoid), and per frame the root rotation, the rotations of the 21 semantic joints' drive bones
(:mod:`monocloth_warp.body.rig`; every other bone stays at its rest rotation) and the root
translation. They give a pose in the project's parameterisation (:mod:`monocloth_warp.body.kinematics`).
Joint rotations are bounded: each axis-angle component is ``limit · tanh(v / limit)`` with a
per-joint limit (:data:`JOINT_LIMITS`, radians; the knee's twist and sideways bend are kept small).

The objective (weights in :class:`BodyFitConfig`):

* **2D landmarks**: Geman–McClure reprojection error of the body's joints, each moved by its
  landmark's calibrated offset (:data:`LANDMARK_OFFSETS`), and nose/ear vertices against
  MediaPipe's 2D landmarks, weighted by their visibility;
* **3D bone directions**: ``1 − cos`` between the body's limb directions and those of MediaPipe's
  world landmarks (turned into the world by the camera). Monocular 2D leaves each limb's depth
  ambiguous; these directions settle it. Their weight decays over the iterations so that the
  image terms have the last word;
* **silhouette**: projected body vertices (a fixed subset) must fall inside the mask — the
  distance transform of the mask's outside, sampled bilinearly at each projected vertex — and the
  mask must be covered — the distance from points sampled in the mask and spread along its
  outline to the nearest projected vertex (a one-sided Chamfer; the outline's points pull the
  body out to the mask's edge, where the inside's are covered anyway). This needs no rasteriser:
  the body's surface is dense enough that its projected vertices stand for its silhouette, and
  the distance transform gives gradients from every pixel away, where a soft rasteriser's edges
  give them only within its blur. Its weight is ten times the landmarks': MediaPipe's points sit
  a few pixels off Anny's joints, the same way in every frame (shoulders above them), and the
  silhouette is what places the body on the image (docs/benchmarks/prepare.md, 2026-12-25);
* **temporal smoothness**: second differences of joint positions and of rotations over time;
* **priors**: small axis-angle magnitudes and a phenotype near the average.

Initialisation: the root rotation from MediaPipe's 3D hips and shoulders, the translation from
the 2D hips' centre at the depth where the torso has its image length.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import roma
import torch
import torch.nn.functional as F

from monocloth_warp.body.rig import BODY_JOINTS
from monocloth_warp.errors import UserError

from .detect import LANDMARK_NAMES, Landmarks

# Per-joint bound of each axis-angle component (radians): (x, y, z) in the parent's rest frame
# (x toward the body's left, y up, z forward).
JOINT_LIMITS: dict[str, tuple[float, float, float]] = {
    "spine1": (0.5, 0.5, 0.4),
    "spine2": (0.4, 0.4, 0.3),
    "spine3": (0.4, 0.4, 0.3),
    "neck": (0.6, 0.8, 0.5),
    "head": (0.6, 0.8, 0.5),
    "left_collar": (0.3, 0.3, 0.3),
    "right_collar": (0.3, 0.3, 0.3),
    "left_hip": (2.2, 0.9, 1.2),
    "right_hip": (2.2, 0.9, 1.2),
    "left_knee": (2.6, 0.2, 0.2),
    "right_knee": (2.6, 0.2, 0.2),
    "left_ankle": (0.8, 0.5, 0.5),
    "right_ankle": (0.8, 0.5, 0.5),
    "left_foot": (0.4, 0.2, 0.2),
    "right_foot": (0.4, 0.2, 0.2),
    "left_shoulder": (2.5, 2.5, 2.5),
    "right_shoulder": (2.5, 2.5, 2.5),
    "left_elbow": (2.6, 2.6, 2.6),
    "right_elbow": (2.6, 2.6, 2.6),
    "left_wrist": (1.0, 1.0, 1.0),
    "right_wrist": (1.0, 1.0, 1.0),
}
# MediaPipe landmark → semantic joint whose (drive bone's) position it marks.
JOINT_LANDMARKS: dict[str, str] = {
    f"{side}_{part}": f"{side}_{joint}"
    for side in ("left", "right")
    for part, joint in (
        ("shoulder", "shoulder"),
        ("elbow", "elbow"),
        ("wrist", "wrist"),
        ("hip", "hip"),
        ("knee", "knee"),
        ("ankle", "ankle"),
        ("foot_index", "foot"),
    )
}
# Where MediaPipe's 2D landmark sits relative to the joint it names, in metres in the canonical
# (star-pose) frame of the joint's drive bone (x toward the body's left, y up, z forward), carried by
# the bone's rotation: for the body's left side as given, the right side mirrored (x negated).
# Learned once, by least squares of the reprojection error against the true bodies of three synthetic
# subjects that are not the benchmark's (two t-shirts and trousers, a dress; other bodies, skin tones,
# cameras and motions; docs/benchmarks/prepare.md, 2026-12-25, b): shoulders and ankles sit 2–3 cm
# above the joints, hips below and in front, toes in front.
LANDMARK_OFFSETS: dict[str, tuple[float, float, float]] = {
    "shoulder": (-0.013, 0.023, 0.002),
    "elbow": (-0.022, 0.014, 0.012),
    "wrist": (-0.004, -0.006, 0.017),
    "hip": (-0.011, -0.016, 0.026),
    "knee": (-0.008, 0.014, -0.007),
    "ankle": (-0.008, 0.028, 0.005),
    "foot_index": (-0.022, -0.002, 0.035),
}


def landmark_offset(name: str) -> tuple[float, float, float]:
    """:data:`LANDMARK_OFFSETS` of a landmark of :data:`JOINT_LANDMARKS` (``left_elbow``, …), mirrored on the right."""
    side, part = name.split("_", 1)
    x, y, z = LANDMARK_OFFSETS[part]
    return (x, y, z) if side == "left" else (-x, y, z)


# Limbs compared as 3D directions: (from, to) landmark names, the same pairs on the body.
BONES = (
    *(
        (f"{s}_{a}", f"{s}_{b}")
        for s in ("left", "right")
        for a, b in (("shoulder", "elbow"), ("elbow", "wrist"), ("hip", "knee"), ("knee", "ankle"))
    ),
    ("right_hip", "left_hip"),
    ("right_shoulder", "left_shoulder"),
)


@dataclass(frozen=True)
class BodyFitConfig:
    """Iterations and weights of the body fit (module docstring).

    ``vertices``: the body's vertices projected for the silhouette; ``mask_points`` drawn inside each
    mask and ``edge_points`` spread along its outline, for the cover term; ``landmark_sigma``: the
    width of the landmarks' Geman–McClure robustifier, a fraction of the image's larger side;
    ``landmark_offsets``: compare each landmark with its joint moved by :data:`LANDMARK_OFFSETS`
    (False: with the joint itself).
    """

    root_iterations: int = 40
    iterations: int = 220
    lr: float = 0.03
    vertices: int = 800
    mask_points: int = 160
    landmarks: float = 1.0
    directions: float = 0.3
    silhouette: float = 10.0
    edge_points: int = 160
    landmark_sigma: float = 0.05
    landmark_offsets: bool = True
    smooth: float = 20.0
    pose_prior: float = 1e-3
    shape_prior: float = 1e-2
    seed: int = 0

    def __post_init__(self) -> None:
        if self.root_iterations < 0 or self.iterations < 0 or self.vertices < 16 or self.mask_points < 16:
            raise ValueError("BodyFitConfig: iterations must be >= 0, vertices and mask_points >= 16")
        if self.lr <= 0:
            raise ValueError(f"BodyFitConfig: lr must be > 0, got {self.lr}")
        for name in ("landmarks", "directions", "silhouette", "smooth", "pose_prior", "shape_prior"):
            if getattr(self, name) < 0:
                raise ValueError(f"BodyFitConfig: the weight {name} must be >= 0, got {getattr(self, name)}")
        if self.edge_points < 0:
            raise ValueError(f"BodyFitConfig: edge_points must be >= 0, got {self.edge_points}")
        if self.landmark_sigma <= 0:
            raise ValueError(f"BodyFitConfig: landmark_sigma must be > 0, got {self.landmark_sigma}")


@dataclass(frozen=True)
class BodyFit:
    """Fitted ``phenotype [6]``, ``pose [N, J, 3, 3]``, ``transl [N, 3]`` (float32 numpy) and the final losses."""

    phenotype: np.ndarray
    pose: np.ndarray
    transl: np.ndarray
    losses: dict[str, float]


def _landmark_index(name: str) -> int:
    return LANDMARK_NAMES.index(name)


class _Problem:
    """The tensors of one fit: targets from landmarks, masks and cameras; the body's subset."""

    def __init__(self, body, landmarks: Landmarks, masks: np.ndarray, K: np.ndarray, viewmats: np.ndarray, cfg):
        self.body, self.cfg = body, cfg
        n, h, w = masks.shape
        self.n, self.h, self.w = n, h, w
        self.scale = float(max(h, w))
        self.K = torch.as_tensor(K, dtype=torch.float32)
        self.R = torch.as_tensor(viewmats[:, :3, :3], dtype=torch.float32)
        self.t = torch.as_tensor(viewmats[:, :3, 3], dtype=torch.float32)
        self.drive = [body.data.bone(name, "drive") for name in BODY_JOINTS]
        self.root = body.data.bone("pelvis", "drive")
        self.limits = torch.tensor([JOINT_LIMITS[name] for name in BODY_JOINTS])
        # Landmark targets.
        vis = torch.as_tensor(landmarks.visibility, dtype=torch.float32) * torch.as_tensor(landmarks.found)[:, None]
        self.points = torch.as_tensor(landmarks.points, dtype=torch.float32)
        self.vis = vis
        self.joint_pairs = [(_landmark_index(lm), body.data.bone(j, "drive")) for lm, j in JOINT_LANDMARKS.items()]
        offsets = [landmark_offset(lm) if cfg.landmark_offsets else (0.0, 0.0, 0.0) for lm in JOINT_LANDMARKS]
        self.offsets = torch.tensor(offsets, dtype=torch.float32)  # [K, 3], canonical frame of each bone
        world_cam = torch.as_tensor(landmarks.world, dtype=torch.float32)
        self.world = world_cam @ self.R  # camera-frame directions → world (Rᵀ x, row vectors)
        self.found = torch.as_tensor(landmarks.found)
        # Vertex subset and the landmark vertices (nose, ears) picked on the canonical template.
        rng = np.random.default_rng(cfg.seed)
        tpl = body.template
        verts = tpl.verts.numpy()
        self.subset = torch.as_tensor(np.sort(rng.choice(len(verts), min(cfg.vertices, len(verts)), replace=False)))
        self.face_pairs = self._face_vertices(verts)
        self.skin_indices = tpl.skin_indices
        self.skin_weights = tpl.skin_weights
        # Silhouette targets: outside distance transform, points inside each mask and on its outline.
        import cv2

        outside = np.stack([cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, 5) for m in masks])
        self.outside = torch.as_tensor(outside / self.scale, dtype=torch.float32)[:, None]
        samples = []
        for m in masks:
            ys, xs = np.nonzero(m)
            pick = rng.choice(len(xs), cfg.mask_points, replace=len(xs) < cfg.mask_points)
            samples.append(np.stack([xs[pick] + 0.5, ys[pick] + 0.5], 1))
        if cfg.edge_points:
            edges = [_edge_samples(m, cfg.edge_points) for m in masks]
            samples = [np.concatenate([a, b]) for a, b in zip(samples, edges, strict=True)]
        self.mask_points = torch.as_tensor(np.stack(samples), dtype=torch.float32)

    def _face_vertices(self, verts: np.ndarray) -> list[tuple[int, int]]:
        """(landmark, vertex) pairs: the nose tip (frontmost head vertex) and the ears (outermost ones)."""
        tpl = self.body.template
        face = np.nonzero(tpl.part_mask("face").numpy())[0]
        nose = face[np.argmax(verts[face, 2])]
        # Head vertices: those whose strongest influence is the head bone; the ears are its widest points.
        strongest = tpl.skin_indices.numpy()[np.arange(len(verts)), tpl.skin_weights.numpy().argmax(1)]
        head = np.nonzero(strongest == self.body.data.bone("head", "drive"))[0]
        ears = head[np.argmax(verts[head, 0])], head[np.argmin(verts[head, 0])]
        return [
            (_landmark_index("nose"), int(nose)),
            (_landmark_index("left_ear"), int(ears[0])),
            (_landmark_index("right_ear"), int(ears[1])),
        ]

    def project(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``x [N, P, 3]`` world → ``(pixels [N, P, 2], depth [N, P])``."""
        cam = x @ self.R.transpose(1, 2) + self.t[:, None]
        z = cam[..., 2].clamp_min(1e-3)
        uv = cam[..., :2] / z[..., None]
        px = uv @ self.K[:, :2, :2].transpose(1, 2) + self.K[:, None, :2, 2]
        return px, z

    def pose_of(self, root: torch.Tensor, joints: torch.Tensor) -> torch.Tensor:
        """``[N, J, 3, 3]`` pose from root rotvecs ``[N, 3]`` and unbounded joint parameters ``[N, 21, 3]``."""
        rotvec = self.limits * torch.tanh(joints / self.limits)
        pose = self.body.identity_pose(self.n)
        pose[:, self.root] = roma.rotvec_to_rotmat(root)
        pose[:, self.drive] = roma.rotvec_to_rotmat(rotvec)
        return pose

    def posed(self, pose: torch.Tensor, shape: torch.Tensor, transl: torch.Tensor):
        """``(joint positions [N, J, 3], subset vertices [N, M, 3], face vertices [N, 3, 3], the joint
        pairs' landmark positions [N, K, 3])``."""
        from monocloth_warp.kernels.lbs import skin_points

        body = self.body
        rest_joints, canonical_joints, canonical_verts = body._shaped(shape, False)
        transforms, pos = body._bones(pose, rest_joints, canonical_joints, transl)
        face_ids = torch.tensor([v for _, v in self.face_pairs])
        ids = torch.cat([self.subset, face_ids])
        verts, _ = skin_points(
            canonical_verts[0, ids], transforms, self.skin_weights[ids], self.skin_indices[ids], check_values=False
        )
        bones = [j for _, j in self.joint_pairs]
        marks = pos[:, bones] + torch.einsum("nkij,kj->nki", transforms[:, bones, :3, :3], self.offsets)
        return pos, verts[:, : len(self.subset)], verts[:, len(self.subset) :], marks


def _edge_samples(mask: np.ndarray, count: int) -> np.ndarray:
    """``[count, 2]`` pixel positions spread evenly along the outer contours of ``mask [H, W]``."""
    import cv2

    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    points = np.concatenate([c[:, 0] for c in contours]).astype(np.float32) + 0.5
    return points[np.linspace(0, len(points), count, endpoint=False).astype(int)]


def _geman_mcclure(sq: torch.Tensor, sigma: float) -> torch.Tensor:
    return sq / (sq + sigma**2)


def _initial_root(problem: _Problem) -> tuple[torch.Tensor, torch.Tensor]:
    """Root rotvecs ``[N, 3]`` and translations ``[N, 3]`` from the landmarks (module docstring)."""
    world = problem.world
    idx = {name: _landmark_index(name) for name in ("left_hip", "right_hip", "left_shoulder", "right_shoulder")}
    hips = 0.5 * (world[:, idx["left_hip"]] + world[:, idx["right_hip"]])
    shoulders = 0.5 * (world[:, idx["left_shoulder"]] + world[:, idx["right_shoulder"]])
    across = (world[:, idx["left_hip"]] - world[:, idx["right_hip"]]) + (
        world[:, idx["left_shoulder"]] - world[:, idx["right_shoulder"]]
    )
    up = shoulders - hips
    x = F.normalize(across, dim=-1)
    y = F.normalize(up - (up * x).sum(-1, keepdim=True) * x, dim=-1)
    z = torch.cross(x, y, dim=-1)
    rot = roma.special_procrustes(torch.stack([x, y, z], dim=-1))
    # A frame without a detection keeps the previous frame's estimate (the first found for leading ones).
    found = problem.found.nonzero().reshape(-1)
    if len(found) == 0:
        raise UserError("body fit: MediaPipe found the person's landmarks in no frame")
    fill = torch.tensor(
        [found[(found <= i).nonzero().max()] if (found <= i).any() else found[0] for i in range(problem.n)]
    )
    rot = rot[fill]
    # Translation: the hips' image centre at the depth where the torso has its image length.
    pts = problem.points
    hip_px = 0.5 * (pts[:, idx["left_hip"]] + pts[:, idx["right_hip"]])
    sh_px = 0.5 * (pts[:, idx["left_shoulder"]] + pts[:, idx["right_shoulder"]])
    torso_px = (sh_px - hip_px).norm(dim=-1).clamp_min(4.0)
    torso_m = up.norm(dim=-1).clamp_min(0.2)
    focal = problem.K[:, 0, 0]
    depth = (focal * torso_m / torso_px)[fill]
    hip_px = hip_px[fill]
    ray = torch.cat([(hip_px - problem.K[:, :2, 2]) / focal[:, None], torch.ones(problem.n, 1)], dim=1)
    cam_point = ray * depth[:, None]
    world_point = ((cam_point - problem.t)[:, None] @ problem.R)[:, 0]
    rest_root = problem.body.rest_joints[problem.root]
    return roma.rotmat_to_rotvec(rot), world_point - rest_root


def fit_body(body, landmarks: Landmarks, masks: np.ndarray, K: np.ndarray, viewmats: np.ndarray,
             config: BodyFitConfig | None = None, log=None) -> BodyFit:  # fmt: skip
    """Fit the phenotype and the poses of every frame (module docstring).

    Args:
        body: an Anny :class:`~monocloth_warp.body.base.BodyModel` (float32, CPU).
        landmarks: MediaPipe landmarks of the N frames. masks: ``[N, H, W]`` bool person masks.
        K: ``[N, 3, 3]``; viewmats: ``[N, 4, 4]`` world → camera.
        log: ``callable(str)`` for progress, or None.
    """
    cfg = config or BodyFitConfig()
    torch.manual_seed(cfg.seed)
    problem = _Problem(body, landmarks, masks, K, viewmats, cfg)
    root0, transl0 = _initial_root(problem)
    root = root0.clone().requires_grad_()
    transl = transl0.clone().requires_grad_()
    joints = torch.zeros(problem.n, len(BODY_JOINTS), 3, requires_grad=True)
    shape_logit = torch.zeros(1, len(body.shape_names), requires_grad=True)
    losses: dict[str, float] = {}
    stages = ((cfg.root_iterations, [root, transl]), (cfg.iterations, [root, transl, joints, shape_logit]))
    for stage, (steps, params) in enumerate(stages):
        optim = torch.optim.Adam(params, lr=cfg.lr)
        for step in range(steps):
            progress = step / max(steps - 1, 1) if stage else 0.0
            optim.zero_grad()
            terms = _objective(problem, root, joints, transl, shape_logit, progress, full=stage == 1)
            total = sum(terms.values())
            total.backward()
            optim.step()
            if log is not None and (step % 50 == 0 or step == steps - 1):
                log(
                    f"body fit stage {stage + 1} step {step}/{steps}: "
                    + ", ".join(f"{k} {v.item():.4f}" for k, v in terms.items())
                )
            losses = {k: float(v.detach()) for k, v in terms.items()}
    with torch.no_grad():
        pose = problem.pose_of(root, joints)
        phenotype = torch.sigmoid(shape_logit)[0]
    return BodyFit(phenotype.numpy().astype(np.float64), pose.numpy(), transl.detach().numpy(), losses)


def _objective(
    problem: _Problem, root, joints, transl, shape_logit, progress: float, full: bool
) -> dict[str, torch.Tensor]:
    cfg = problem.cfg
    shape = torch.sigmoid(shape_logit)
    pose = problem.pose_of(root, joints)
    pos, verts, face, model = problem.posed(pose, shape, transl)
    terms: dict[str, torch.Tensor] = {}
    # 2D landmarks (joints, and the face once the body is being posed).
    lm_ids = [lm for lm, _ in problem.joint_pairs]
    if full:
        lm_ids = lm_ids + [lm for lm, _ in problem.face_pairs]
        model = torch.cat([model, face], dim=1)
    else:  # placing the root: the torso's landmarks only
        keep = [i for i, lm in enumerate(lm_ids) if "hip" in LANDMARK_NAMES[lm] or "shoulder" in LANDMARK_NAMES[lm]]
        lm_ids, model = [lm_ids[i] for i in keep], model[:, keep]
    px, _ = problem.project(model)
    sq = ((px - problem.points[:, lm_ids]) / problem.scale).pow(2).sum(-1)
    vis = problem.vis[:, lm_ids]
    terms["landmarks"] = cfg.landmarks * (vis * _geman_mcclure(sq, cfg.landmark_sigma)).sum() / vis.sum().clamp_min(1)
    # 3D directions.
    lm_pos = {lm: j for lm, j in problem.joint_pairs}
    a = [_landmark_index(x) for x, _ in BONES]
    b = [_landmark_index(y) for _, y in BONES]
    target = F.normalize(problem.world[:, b] - problem.world[:, a], dim=-1)
    mine = F.normalize(pos[:, [lm_pos[i] for i in b]] - pos[:, [lm_pos[i] for i in a]], dim=-1)
    weight = torch.minimum(problem.vis[:, a], problem.vis[:, b])
    decay = 1.0 - 0.9 * progress
    terms["directions"] = (
        cfg.directions * decay * (weight * (1 - (target * mine).sum(-1))).sum() / weight.sum().clamp_min(1)
    )
    if full:
        vpx, _ = problem.project(verts)
        grid = torch.stack([vpx[..., 0] / problem.w * 2 - 1, vpx[..., 1] / problem.h * 2 - 1], dim=-1)
        inside = F.grid_sample(problem.outside, grid[:, None], align_corners=False, padding_mode="border")
        # Nearest projected vertex of each mask point, found without gradients (cdist's backward is
        # the slowest part otherwise); the distance to it carries them.
        with torch.no_grad():
            nearest = torch.cdist(problem.mask_points, vpx, compute_mode="use_mm_for_euclid_dist").argmin(dim=-1)
        closest = torch.gather(vpx, 1, nearest[..., None].expand(-1, -1, 2))
        cover = (problem.mask_points - closest).norm(dim=-1) / problem.scale
        terms["silhouette"] = cfg.silhouette * (inside.mean() + cover.mean())
        # Temporal smoothness on joints (metres) and joint parameters.
        if problem.n > 2:
            acc = pos[2:] - 2 * pos[1:-1] + pos[:-2]
            terms["smooth"] = (
                cfg.smooth * acc.pow(2).sum(-1).mean()
                + 0.1 * cfg.smooth * (joints[2:] - 2 * joints[1:-1] + joints[:-2]).pow(2).mean()
            )
        terms["prior"] = cfg.pose_prior * joints.pow(2).mean() + cfg.shape_prior * (shape - 0.5).pow(2).sum()
    return terms


def load_poses(path, n: int, num_joints: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Poses the user supplies: an ``.npz`` with ``pose [N, J, 3, 3]`` (or ``pose_rotvec [N, J, 3]``),
    ``transl [N, 3]`` and optionally ``phenotype [6]``. Returns ``(pose, transl, phenotype or None)``."""
    try:
        data = np.load(path)
        keys = set(data.files)
    except (OSError, ValueError) as err:
        raise UserError(f"--poses {path}: cannot read the .npz file ({err})") from err
    if "pose" in keys:
        pose = np.asarray(data["pose"], np.float32)
    elif "pose_rotvec" in keys:
        pose = roma.rotvec_to_rotmat(torch.as_tensor(data["pose_rotvec"], dtype=torch.float32)).numpy()
    else:
        raise UserError(f"--poses {path}: expected pose [N, {num_joints}, 3, 3] or pose_rotvec [N, {num_joints}, 3]; "
                        f"found keys {sorted(keys)}")  # fmt: skip
    if pose.shape != (n, num_joints, 3, 3):
        raise UserError(f"--poses {path}: pose has shape {list(pose.shape)}, expected [{n}, {num_joints}, 3, 3] "
                        f"({n} frames, Anny's {num_joints} bones)")  # fmt: skip
    transl = np.asarray(data["transl"], np.float32) if "transl" in keys else np.zeros((n, 3), np.float32)
    if transl.shape != (n, 3):
        raise UserError(f"--poses {path}: transl has shape {list(transl.shape)}, expected [{n}, 3]")
    phenotype = np.asarray(data["phenotype"], np.float64).reshape(-1) if "phenotype" in keys else None
    if phenotype is not None and (phenotype.shape != (6,) or not ((phenotype >= 0) & (phenotype <= 1)).all()):
        raise UserError(f"--poses {path}: phenotype must be 6 values in [0, 1], got {phenotype.tolist()}")
    if not (np.isfinite(pose).all() and np.isfinite(transl).all()):
        raise UserError(f"--poses {path}: NaN or infinite values")
    return pose, transl, phenotype
