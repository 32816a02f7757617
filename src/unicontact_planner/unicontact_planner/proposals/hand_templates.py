"""Hand shape templates: which contact configurations a hand can make at all.

A template is one joint configuration of the hand (floating base at identity) with, for
every contact frame, the pad centre (ContactSurface.tip_index) and its outward pad normal
in the root frame. Sampled once per robot (seeded, self-collision free) and cached.

Two users:
  - HeuristicInitializer (proposals/initializers.py) scores candidate contact tuples by how well some
    template matches them, so proposals are ones the hand can reach (a random tuple on a
    6 cm box is often wider than the hand or needs fingertips facing away from each other);
  - the pipeline hands the best-matching templates' joint values to the IK as seeds.

The match uses features that a rigid motion does not change, so no pose search is needed:
for contacts p_i with inward normals n_i (pads face the object, so a pad's outward normal
should equal the contact's inward normal), per pair i<j
    d_ij = |p_j - p_i| [m],   c_ij = n_i . n_j,
and per ordered pair a_ij = n_i . (p_j - p_i) / d_ij (the pad at i faces towards j).
A pair of contact frames whose pad normals keep one angle in every template (within
RIGID_SPREAD: a parallel jaw's two pads) is matched on d alone: its flat pads cannot meet
normals off that angle, so the IK touches them with a pad edge (ik_stage_one.realign),
and c, a say nothing about whether it can.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from ..ik.kinematics import PointKinematics

DISTANCE_SCALE = 0.01   # [m] of pair-distance mismatch that costs 1
DOT_SCALE = 0.35        # normal-normal and normal-chord cosine mismatch that costs 1
MAX_TEMPLATES = 256
BODY_EXCLUSION = 0.015  # [m]
BODY_SAMPLES = 600      # link samples kept per template for the collision score
RIGID_SPREAD = np.radians(1.0)  # [rad] pad-normal angle range of a rigid frame pair


@dataclass(frozen=True)
class HandTemplates:
    configs: np.ndarray       # [M, nq] joint configurations, base at identity when floating
    pads: np.ndarray          # [M, F, 3] pad centres in the root frame [m]
    pad_normals: np.ndarray   # [M, F, 3] outward unit pad normals, root frame
    frames: tuple[str, ...]   # F contact frame names, the robot's contact_frames order
    body: np.ndarray          # [M, S, 3] link surface samples in the root frame [m], except
                              # those within BODY_EXCLUSION of a pad (they touch by design)

    @property
    def count(self) -> int:
        return len(self.configs)


def pair_features(points: np.ndarray, normals: np.ndarray):
    """Rigid-motion invariant features of K points [..., K, 3] with unit normals.

    Returns d [..., P], c [..., P] over the P = K(K-1)/2 pairs i<j (itertools order) and
    a [..., 2P] over ordered pairs (i, j) then (j, i)."""
    K = points.shape[-2]
    pairs = list(itertools.combinations(range(K), 2))
    if not pairs:
        shape = points.shape[:-2]
        return np.zeros(shape + (0,)), np.zeros(shape + (0,)), np.zeros(shape + (0,))
    i, j = np.array(pairs).T
    chord = points[..., j, :] - points[..., i, :]
    d = np.linalg.norm(chord, axis=-1)
    u = chord / np.maximum(d, 1e-9)[..., None]
    c = np.einsum("...k,...k->...", normals[..., i, :], normals[..., j, :])
    a = np.concatenate([np.einsum("...k,...k->...", normals[..., i, :], u),
                        -np.einsum("...k,...k->...", normals[..., j, :], u)], axis=-1)
    return d, c, a


def rigid_frame_pairs(pad_normals: np.ndarray) -> set[frozenset]:
    """{frozenset({f, g})} of contact-frame indices whose pad normals [M, F, 3] keep one
    angle (within RIGID_SPREAD) over the M templates."""
    F = pad_normals.shape[1]
    rigid = set()
    for f, g in itertools.combinations(range(F), 2):
        cos = np.clip(np.einsum("mk,mk->m", pad_normals[:, f], pad_normals[:, g]), -1.0, 1.0)
        if np.ptp(np.arccos(cos)) <= RIGID_SPREAD:
            rigid.add(frozenset((f, g)))
    return rigid


def _feature_weights(maps: np.ndarray, rigid: set[frozenset]) -> np.ndarray:
    """[A, D] 1/0 weight of each scaled pair feature per assignment: the normal features
    (c, a) of a pair assigned to a rigid frame pair count 0."""
    K = maps.shape[1]
    pairs = list(itertools.combinations(range(K), 2))
    P = len(pairs)
    weights = np.ones((len(maps), 4 * P))
    for row, amap in enumerate(maps):
        for k, (i, j) in enumerate(pairs):
            if frozenset((int(amap[i]), int(amap[j]))) in rigid:
                weights[row, [P + k, 2 * P + k, 3 * P + k]] = 0.0
    return weights


def assignments(num_contacts: int, num_frames: int) -> np.ndarray:
    """[A, K] every injective map contact -> contact frame."""
    return np.array(list(itertools.permutations(range(num_frames), num_contacts)), dtype=int)


def _feature_vectors(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """[..., D] the pair features, each divided by its scale (so squared distance = cost)."""
    d, c, a = pair_features(points, normals)
    return np.concatenate([d / DISTANCE_SCALE, c / DOT_SCALE, a / DOT_SCALE], axis=-1)


class TemplateMatcher:
    """Nearest (template, assignment) for K-contact tuples, by one matrix product.

    cost(b, m, a) = sum_k w_ak (x_bk - y_mak)^2 / P with x, y the scaled pair features and
    w the weights of _feature_weights; about 1 per cm of pair-distance error (or 0.35 of
    cosine error) per pair."""

    def __init__(self, templates: HandTemplates, num_contacts: int) -> None:
        self.templates = templates
        self.maps = assignments(num_contacts, len(templates.frames))        # [A, K]
        self.num_pairs = num_contacts * (num_contacts - 1) // 2
        y = _feature_vectors(templates.pads[:, self.maps], templates.pad_normals[:, self.maps])
        self._y = y.reshape(-1, y.shape[-1])                                # [M*A, D]
        weights = _feature_weights(self.maps, rigid_frame_pairs(templates.pad_normals))
        self._w = np.tile(weights, (templates.count, 1))                    # [M*A, D]
        self._wy = self._w * self._y
        self._wy2 = np.einsum("ij,ij->i", self._wy, self._y)

    def match(self, points: np.ndarray, normals: np.ndarray):
        """For tuples points/normals [B, K, 3]: cost [B], template [B], assignment [B, K]
        (contact i -> contact frame index) of the best match."""
        B = len(points)
        if self.num_pairs == 0:
            return np.zeros(B), np.zeros(B, dtype=int), np.tile(self.maps[0], (B, 1))
        x = _feature_vectors(points, normals)                               # [B, D]
        d2 = (x * x) @ self._w.T + self._wy2[None] - 2.0 * x @ self._wy.T
        best = np.argmin(d2, axis=1)
        cost = np.maximum(d2[np.arange(B), best], 0.0) / self.num_pairs
        template, amap = np.divmod(best, len(self.maps))
        return cost, template, self.maps[amap]

    def template_costs(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """[M] squared feature distance of one tuple (points/normals [K, 3]) to each
        template, at that template's best assignment."""
        x = _feature_vectors(points, normals)
        cost = (self._w * (self._y - x) ** 2).sum(axis=1)
        return cost.reshape(self.templates.count, -1).min(axis=1)


def place(templates: HandTemplates, template: int, amap: np.ndarray, points: np.ndarray,
          normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation R [3,3] and translation t [3] [m] putting the template's assigned pads on
    the contacts (rigid fit of pad centres and normals, ik_seeds.kabsch)."""
    from ..ik.seeds import PAD_SCALE, kabsch

    R, t, _ = kabsch(templates.pads[template, amap], points, np.ones(len(points)),
                     templates.pad_normals[template, amap], normals, PAD_SCALE)
    return R, t


def placed_penetration(templates: HandTemplates, template: int, R: np.ndarray,
                       t: np.ndarray, field) -> float:
    """Deepest link sample of the placed template inside the object (PotentialField) [m]."""
    return field.penetration(templates.body[template] @ R.T + t)


_CACHE: dict[int, tuple[object, HandTemplates]] = {}
_MATCHERS: dict[tuple[int, int], TemplateMatcher] = {}


def matcher(templates: HandTemplates, num_contacts: int) -> TemplateMatcher:
    """The (cached) TemplateMatcher of `templates` for K = num_contacts."""
    key = (id(templates), num_contacts)
    m = _MATCHERS.get(key)
    if m is None or m.templates is not templates:
        m = _MATCHERS[key] = TemplateMatcher(templates, num_contacts)
    return m


def _add_template(kin, q, frame_ids, tips, tip_normals, body_frames, body_points,
                  configs, pads, pad_normals, body) -> None:
    kin.update(q)
    configs.append(q)
    pads.append(kin.positions(frame_ids, tips))
    pad_normals.append(np.einsum("fij,fj->fi", kin.rotations(frame_ids), tip_normals))
    body.append(kin.positions(body_frames, body_points))


def hand_templates(robot, count: int = MAX_TEMPLATES, seed: int = 0) -> HandTemplates:
    """The robot's templates: the mid configuration plus seeded random joint values,
    self-collision free (pairs colliding at neutral excepted; when no candidate is, the
    least colliding ones), built once and cached."""
    entry = _CACHE.get(id(robot))
    if entry is not None and entry[0] is robot:
        return entry[1]
    from ..ik.solver import default_collisions  # late: ik imports this module's users

    rng = np.random.default_rng(seed)
    surfaces = [robot.contact_surfaces[f] for f in robot.contact_frames]
    frame_ids = np.array([s.frame_id for s in surfaces])
    tips = np.array([s.points[s.tip_index] for s in surfaces])
    tip_normals = np.array([s.normals[s.tip_index] for s in surfaces])
    kin = PointKinematics(robot.model)
    ignored = default_collisions(robot)
    identity = np.array([0.0, 0.0, 0.0, 1.0])
    samples = robot.link_samples
    keep = np.unique(np.linspace(0, len(samples.points) - 1,
                                 min(BODY_SAMPLES, len(samples.points))).astype(int))
    # samples of a contact link near its own pad touch the object by design: not counted
    body_frames, body_points = samples.frame_ids[keep], samples.points[keep]
    near_pad = np.zeros(len(keep), dtype=bool)
    for fid, tip in zip(frame_ids, tips):
        near_pad |= (body_frames == fid) & (np.linalg.norm(body_points - tip, axis=1)
                                            < BODY_EXCLUSION)
    body_frames, body_points = body_frames[~near_pad], body_points[~near_pad]
    configs, pads, pad_normals, body = [], [], [], []
    candidates = [robot.mid_configuration()] + [robot.random_configuration(rng)
                                                for _ in range(3 * count)]
    fewest: list[tuple[int, int]] = []   # (colliding pairs, candidate) when none is free
    for i, q in enumerate(candidates):
        if robot.floating_base:
            q = candidates[i] = robot.with_base_pose(q, np.zeros(3), identity)
        hits = sum(p not in ignored for p in robot.self_collisions(q))
        if hits:
            fewest.append((hits, i))
            continue
        _add_template(kin, q, frame_ids, tips, tip_normals, body_frames, body_points,
                      configs, pads, pad_normals, body)
        if len(configs) == count:
            break
    if not configs:
        # Joint ranges that curl every finger into the palm (ranges a description relies
        # on couplings to keep sane): the least colliding candidates, the IK separates them.
        for _, i in sorted(fewest)[:count]:
            _add_template(kin, candidates[i], frame_ids, tips, tip_normals, body_frames,
                          body_points, configs, pads, pad_normals, body)
    templates = HandTemplates(np.array(configs), np.array(pads), np.array(pad_normals),
                              tuple(robot.contact_frames), np.array(body))
    _CACHE[id(robot)] = (robot, templates)
    return templates


def best_templates(templates: HandTemplates, points: np.ndarray, normals: np.ndarray,
                   limit: int = 3) -> list[np.ndarray]:
    """Joint configurations of the `limit` templates that best match one contact tuple
    (points/normals [K, 3]); the IK seeds its rigid palm fit from them."""
    K = len(points)
    if K < 2 or K > len(templates.frames):
        return []
    order = np.argsort(matcher(templates, K).template_costs(points, normals),
                       kind="stable")[:limit]
    return [templates.configs[m].copy() for m in order]
