"""RobotModel: a loaded URDF as pinocchio kinematics + coal collision + contact surfaces.

Frames: "world" is the frame the root link is placed in (the object frame in synthesis).
Configurations q are pinocchio configurations [nq]; a floating base puts
q[:7] = (x, y, z [m], qx, qy, qz, qw). Mimic joints (URDF <mimic>, MJCF couplings) are
pinocchio `JointModelMimic` (no q or v entries of their own), so every q this class
produces or reports satisfies them.

Planning limits: `lower`/`upper` [nq] are what every planner part reads (IK bounds and
clamps, seeds, mid/random/feature configurations). They are the pinocchio model's limits,
narrowed by the sidecar's `joint_limit_margins` (robots/catalog.py; `narrowed_limits`):
a downstream controller refuses targets within some margin of the URDF limits
(unicontact_control keeps 0.05 rad from MOVO's arm limits), so the planner must not plan
there. The pinocchio model itself keeps the description's true limits (`full_lower`/
`full_upper` are its limits before the margins), and so does the independent checker
(bench/checks.py, which reads the URDF XML and builds its own model).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from unicontact_perception.errors import InvalidInput, RobotModelError

from .catalog import joint_margin
from .couplings import intersect_range   # the MJCF couplings' range rule
from .samples import SamplingConfig, dense_cloud


@dataclass(frozen=True)
class ContactSurface:
    """Where on a contact link a contact may be made (fingertip surface), link frame [m]."""

    link: str
    frame_id: int
    points: np.ndarray     # [M,3] candidate contact points on the collision surface
    normals: np.ndarray    # [M,3] outward unit normals
    tip_index: int         # default contact point: fingertip pad centre


@dataclass(frozen=True)
class LinkSamples:
    """Surface samples of every collision body, each local to its parent link frame [m]."""

    frame_ids: np.ndarray        # [L] int, pinocchio frame of the sample's link
    points: np.ndarray           # [L,3]
    normals: np.ndarray          # [L,3] outward unit normals
    link_names: list[str]        # [L]
    is_contact_link: np.ndarray  # [L] bool


@dataclass(frozen=True)
class JointInfo:
    """One non-fixed URDF joint as it appears in the model (or locked out of it)."""

    name: str
    idx_q: int = -1            # -1 for locked joints
    nq: int = 1                # 2 for continuous (cos, sin)
    leader: str | None = None  # mimic: value = scaling * leader + offset
    scaling: float = 1.0
    offset: float = 0.0
    locked_value: float | None = None


def _skew_batch(r: np.ndarray) -> np.ndarray:
    out = np.zeros((len(r), 3, 3))
    out[:, 0, 1], out[:, 0, 2] = -r[:, 2], r[:, 1]
    out[:, 1, 0], out[:, 1, 2] = r[:, 2], -r[:, 0]
    out[:, 2, 0], out[:, 2, 1] = -r[:, 1], r[:, 0]
    return out


SELF_COLLISION_TOLERANCE = 1e-3  # [m] overlap of two robot bodies still accepted
BOUNDED_WIDTH = 1e6  # [rad or m] a wider range counts as unbounded (as ik_kinematics does)


def _bounded(lo: float, hi: float) -> bool:
    return bool(np.isfinite(lo) and np.isfinite(hi) and hi - lo < BOUNDED_WIDTH)


def _shrunk(lo: float, hi: float, margin: float) -> tuple[float, float]:
    """[lo + margin, hi - margin]; a range narrower than 2 margin becomes its midpoint
    (a zero-width range: the joint does not move while planning), never inverted."""
    if hi - lo >= 2.0 * margin:
        return lo + margin, hi - margin
    mid = 0.5 * (lo + hi)
    return mid, mid


def narrowed_limits(joints: list[JointInfo], lower: np.ndarray, upper: np.ndarray,
                    margins: tuple[tuple[str, float], ...],
                    follower_limits: dict[str, tuple[float, float]]
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Planning limits (copies of `lower`/`upper` [nq]) under `joint_limit_margins`.

    For every independent, bounded (finite range), one-q joint (revolute, prismatic; a
    continuous joint has no limits to keep away from): its range [lo, hi] becomes
    [lo + m, hi - m] with m its margin (robots/catalog.py `joint_margin`: the last
    matching pattern; none: 0); a range narrower than 2 m becomes its midpoint. Then,
    for each mimic follower f = s * leader + o of that joint that a pattern matches and
    whose own range (`follower_limits`: the description's, a follower has no q) is
    bounded: that range is shrunk the same way by its own margin, mapped through the
    mimic relation and intersected with the leader's (`couplings.intersect_range`, the rule the
    MJCF couplings narrow leaders with), so every leader value keeps the follower inside
    its own range minus margin. If the intersection is empty (the margins cannot all be
    kept), the leader is pinned at the midpoint of the conflict, clipped into its range
    before margins. Followers no pattern matches leave their leader as it was (URDF
    mimic followers are otherwise not range-checked by the planner; MJCF followers are,
    by robots/couplings.py). Locked joints are out of q: untouched.
    """
    lo_out, hi_out = np.array(lower, float), np.array(upper, float)
    if not margins:
        return lo_out, hi_out
    followers: dict[str, list[JointInfo]] = {}
    for j in joints:
        if j.leader is not None and j.locked_value is None:
            followers.setdefault(j.leader, []).append(j)
    for j in joints:
        if j.leader is not None or j.locked_value is not None or j.nq != 1:
            continue
        lo, hi = float(lower[j.idx_q]), float(upper[j.idx_q])
        if not _bounded(lo, hi):
            continue
        rng = _shrunk(lo, hi, joint_margin(margins, j.name) or 0.0)
        for f in followers.get(j.name, []):
            m_f = joint_margin(margins, f.name)
            own = follower_limits.get(f.name)
            if m_f is None or own is None or not _bounded(*own) or abs(f.scaling) < 1e-12:
                continue
            f_lo, f_hi = _shrunk(own[0], own[1], m_f)
            rng = intersect_range(rng, (f_lo - f.offset) / f.scaling,
                                  (f_hi - f.offset) / f.scaling)
        if rng[0] > rng[1]:
            mid = float(np.clip(0.5 * (rng[0] + rng[1]), lo, hi))
            rng = (mid, mid)
        lo_out[j.idx_q], hi_out[j.idx_q] = rng
    return lo_out, hi_out


@dataclass(frozen=True)
class SelfContacts:
    """Overlapping body pairs (RobotModel.self_contacts): frames [C] and local witness points
    [C,3] of the first (a) and second (b) body, world normals a -> b [C,3], signed
    distances [C] [m] (negative: overlap)."""

    frames_a: np.ndarray
    points_a: np.ndarray
    frames_b: np.ndarray
    points_b: np.ndarray
    normals: np.ndarray
    distances: np.ndarray

    @staticmethod
    def empty() -> "SelfContacts":
        z = np.zeros((0, 3))
        return SelfContacts(np.zeros(0, int), z, np.zeros(0, int), z, z, np.zeros(0))


@dataclass(eq=False)
class RobotModel:
    """Immutable after construction (built by `load_robot`, cached there).

    `urdf_path` is the description file (URDF, or MJCF when `description_format` is
    "mjcf"); "" for a robot loaded from a robot_description string. `collision_model`
    holds the description's collision surfaces (primitives, outward-wound triangle meshes;
    an MJCF mesh as its convex hull, as MuJoCo collides it): surface samples come from it.
    `convex_model` holds the same bodies as convex coal shapes (each mesh as its hull or a
    convex decomposition, robots/convex.py): every collision query runs on it, with coal's
    signed distance. `lower`/`upper` [nq] are the planning limits: the model's, narrowed
    by `limit_margins` (module docstring, `narrowed_limits`); `full_lower`/`full_upper`
    the same before the margins. Methods share one internal pinocchio Data: safe to call
    repeatedly, not from several threads at once.
    """

    name: str
    urdf_path: str
    floating_base: bool
    model: pin.Model
    collision_model: pin.GeometryModel
    contact_frames: list[str]
    contact_surfaces: dict[str, ContactSurface]
    link_samples: LinkSamples
    joints: list[JointInfo]
    description: str = ""
    convex_model: pin.GeometryModel | None = None   # default: built from collision_model
    description_format: str = "urdf"                # "urdf" | "mjcf"
    # link pairs the description never lets collide (MJCF <exclude>, contype/conaffinity)
    excluded_pairs: frozenset = frozenset()
    # sidecar joint_limit_margins ((pattern, margin), ...) and the description's own range
    # of every 1-DOF joint (mimic followers included): planning limits, `narrowed_limits`
    limit_margins: tuple = ()
    description_limits: dict = field(default_factory=dict)
    _cloud_source: tuple | None = field(default=None, repr=False)  # (frame_ids, pts) dense

    def __post_init__(self) -> None:
        if self.convex_model is None:
            from .convex import convex_geometry_model

            self.convex_model = convex_geometry_model(self.collision_model)
        self._data = self.model.createData()
        self._gdata = pin.GeometryData(self.collision_model)
        self._cdata = pin.GeometryData(self.convex_model)
        shapes = [o.geometry for o in self.convex_model.geometryObjects]
        for shape in shapes:
            shape.computeLocalAABB()
        self._aabb_centres = np.array([np.asarray(g.aabb_center, float) for g in shapes]
                                      ).reshape(-1, 3)
        self._aabb_radii = np.array([float(g.aabb_radius) for g in shapes])
        self.joint_names = [j.name for j in self.joints]
        self._by_name = {j.name: j for j in self.joints}
        self.independent_joints = [j for j in self.joints
                                   if j.leader is None and j.locked_value is None]
        self.dof = int(self.model.nv - (6 if self.floating_base else 0))
        lo = np.array(self.model.lowerPositionLimit, float)
        hi = np.array(self.model.upperPositionLimit, float)
        if self.floating_base:
            lo[:3], hi[:3] = -np.inf, np.inf
            lo[3:7], hi[3:7] = -1.0, 1.0
        for j in self.independent_joints:
            if j.nq == 2:
                lo[j.idx_q:j.idx_q + 2], hi[j.idx_q:j.idx_q + 2] = -1.0, 1.0
        self.full_lower, self.full_upper = lo, hi    # before joint_limit_margins
        self.lower, self.upper = narrowed_limits(self.joints, lo, hi, tuple(
            self.limit_margins), dict(self.description_limits))
        self.velocity_limits = {j.name: float(self.model.velocityLimit[
            self.model.joints[self.model.getJointId(j.name)].idx_v])
            for j in self.independent_joints}
        self._pairs: dict[bool, list[tuple[int, int]]] = {}

    # ----- configurations -------------------------------------------------------------
    def _angle_range(self, j: JointInfo) -> tuple[float, float]:
        if j.nq == 2:
            return -np.pi, np.pi
        return float(self.lower[j.idx_q]), float(self.upper[j.idx_q])

    def _set(self, q: np.ndarray, j: JointInfo, value: float) -> None:
        if j.nq == 2:
            q[j.idx_q:j.idx_q + 2] = np.cos(value), np.sin(value)
        else:
            q[j.idx_q] = value

    def _get(self, q: np.ndarray, j: JointInfo) -> float:
        if j.nq == 2:
            return float(np.arctan2(q[j.idx_q + 1], q[j.idx_q]))
        return float(q[j.idx_q])

    def neutral(self) -> np.ndarray:
        """pinocchio neutral configuration, joints clamped into their limits."""
        return self.clamp(pin.neutral(self.model))

    def mid_configuration(self) -> np.ndarray:
        q = pin.neutral(self.model)
        for j in self.independent_joints:
            self._set(q, j, 0.5 * sum(self._angle_range(j)))
        return q

    def random_configuration(self, rng: np.random.Generator) -> np.ndarray:
        q = pin.neutral(self.model)
        for j in self.independent_joints:
            self._set(q, j, rng.uniform(*self._angle_range(j)))
        return q

    def clamp(self, q: np.ndarray) -> np.ndarray:
        q = np.clip(np.asarray(q, float), self.lower, self.upper)
        return pin.normalize(self.model, q)

    def integrate(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        return pin.integrate(self.model, np.asarray(q, float), np.asarray(dq, float))

    def joint_positions(self, q: np.ndarray) -> dict[str, float]:
        """Every non-fixed URDF joint [rad or m], mimic and locked joints included."""
        out: dict[str, float] = {}
        for j in self.joints:
            if j.locked_value is not None:
                out[j.name] = float(j.locked_value)
            elif j.leader is not None:
                out[j.name] = j.scaling * self._get(q, self._by_name[j.leader]) + j.offset
            else:
                out[j.name] = self._get(q, j)
        return out

    def configuration_from(self, joint_positions: dict[str, float],
                           base_position=None, base_orientation_xyzw=None) -> np.ndarray:
        """q from named joint values; unspecified joints stay at `neutral()`.

        Mimic and locked joints may be given; they must agree with their leader / locked
        value to 1e-6 (else `InvalidInput`), they cannot be set independently.
        """
        q = self.neutral()
        unknown = [n for n in joint_positions if n not in self._by_name]
        if unknown:
            raise InvalidInput(f"robot {self.name}: unknown joints {unknown}", joints=unknown)
        for name, value in joint_positions.items():
            j = self._by_name[name]
            if j.leader is None and j.locked_value is None:
                self._set(q, j, float(value))
        got = self.joint_positions(q)
        for name, value in joint_positions.items():
            if abs(got[name] - float(value)) > 1e-6 and self._by_name[name].nq == 1:
                raise InvalidInput(f"robot {self.name}: joint '{name}' = {value} disagrees "
                                   f"with its mimic leader / locked value ({got[name]})",
                                   joint=name)
        if base_position is not None or base_orientation_xyzw is not None:
            q = self.with_base_pose(q, base_position if base_position is not None else
                                    np.zeros(3), base_orientation_xyzw if
                                    base_orientation_xyzw is not None else [0, 0, 0, 1])
        return q

    def base_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Root link pose in world: position [m], quaternion xyzw."""
        if self.floating_base:
            return np.array(q[:3], float), np.array(q[3:7], float)
        return np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0])

    def with_base_pose(self, q: np.ndarray, position, orientation_xyzw) -> np.ndarray:
        if not self.floating_base:
            raise InvalidInput(f"robot {self.name} has a fixed base; its pose cannot be set")
        quat = np.asarray(orientation_xyzw, float)
        norm = np.linalg.norm(quat)
        if not np.isfinite(norm) or norm < 1e-9:
            raise InvalidInput("base orientation quaternion has zero norm", quat=quat.tolist())
        q = np.array(q, float)
        q[:3], q[3:7] = np.asarray(position, float), quat / norm
        return q

    # ----- kinematics -----------------------------------------------------------------
    def frame_id(self, frame: str | int) -> int:
        if isinstance(frame, (int, np.integer)):
            return int(frame)
        if not self.model.existFrame(frame):
            raise RobotModelError(f"robot {self.name} has no frame '{frame}'", frame=frame)
        return int(self.model.getFrameId(frame))

    def frame_placement(self, q: np.ndarray, frame: str | int) -> pin.SE3:
        fid = self.frame_id(frame)
        pin.forwardKinematics(self.model, self._data, np.asarray(q, float))
        return pin.updateFramePlacement(self.model, self._data, fid).copy()

    def _frame_rt(self, frame_ids: np.ndarray):
        uniq, inv = np.unique(np.asarray(frame_ids, int), return_inverse=True)
        uniq = [int(f) for f in uniq]
        rot = np.stack([self._data.oMf[f].rotation for f in uniq])
        tr = np.stack([self._data.oMf[f].translation for f in uniq])
        return uniq, inv, rot, tr

    def point_positions(self, q, frame_ids, local_points) -> np.ndarray:
        """World positions [L,3] of points fixed in the given frames."""
        pin.framesForwardKinematics(self.model, self._data, np.asarray(q, float))
        _, inv, rot, tr = self._frame_rt(frame_ids)
        return np.einsum("lij,lj->li", rot[inv], np.asarray(local_points, float)) + tr[inv]

    def point_jacobians(self, q, frame_ids, local_points) -> np.ndarray:
        """d(world point)/dv [L,3,nv] (LOCAL_WORLD_ALIGNED translational Jacobians)."""
        q = np.asarray(q, float)
        pin.computeJointJacobians(self.model, self._data, q)
        pin.updateFramePlacements(self.model, self._data)
        uniq, inv, rot, _ = self._frame_rt(frame_ids)
        jac = np.stack([pin.getFrameJacobian(self.model, self._data, int(f),
                                             pin.LOCAL_WORLD_ALIGNED) for f in uniq])
        r = np.einsum("lij,lj->li", rot[inv], np.asarray(local_points, float))
        # v_p = v_o + w x r  =>  J_p = J_v - [r]x J_w
        return jac[inv, :3] - np.einsum("lij,ljk->lik", _skew_batch(r), jac[inv, 3:])

    # ----- clouds and features ------------------------------------------------------
    def robot_cloud(self, q, num_points: int = 1024, rng: np.random.Generator | None = None
                    ) -> np.ndarray:
        """[num_points,3] world surface samples of all collision bodies (area-uniform).

        Without `rng` the first `num_points` of a fixed farthest-point ordering are used,
        so the same q always gives the same cloud.
        """
        if self._cloud_source is None:
            object.__setattr__(self, "_cloud_source",
                               dense_cloud(self.model, self.collision_model, SamplingConfig()))
        fids, pts = self._cloud_source
        if rng is None:
            idx = np.arange(num_points) % len(pts)
        else:
            idx = rng.choice(len(pts), size=num_points, replace=num_points > len(pts))
        return self.point_positions(q, fids[idx], pts[idx])

    def feature_configurations(self) -> np.ndarray:
        """[2*dof+1, nq]: all mid-range, then each independent joint at lower then upper
        (others mid), base at identity (paper §3.2)."""
        mid = self.mid_configuration()
        rows = [mid]
        for j in self.independent_joints:
            for value in self._angle_range(j):
                q = mid.copy()
                self._set(q, j, value)
                rows.append(q)
        return np.stack(rows)

    # ----- collisions ---------------------------------------------------------------
    def _collision_pairs(self, ignore_adjacent: bool) -> list[tuple[int, int]]:
        """Body pairs to test. Bodies of one link are never tested, nor links the
        description excludes (`excluded_pairs`). With `ignore_adjacent`,
        bodies on the same or directly connected joints are skipped, and so are pairs that
        collide at the neutral configuration or in >= 90 % of 64 random ones (seeded): the
        "default" / "always" pairs a MoveIt SRDF would disable (e.g. overlapping boxes of
        a URDF's thumb base and palm)."""
        if ignore_adjacent not in self._pairs:
            objs = self.convex_model.geometryObjects
            parents = self.model.parents
            links = [self.model.frames[o.parentFrame].name for o in objs]
            pairs = []
            for a in range(len(objs)):
                for b in range(a + 1, len(objs)):
                    ja, jb = objs[a].parentJoint, objs[b].parentJoint
                    if objs[a].parentFrame == objs[b].parentFrame or \
                            frozenset((links[a], links[b])) in self.excluded_pairs:
                        continue
                    if ignore_adjacent and (ja == jb or parents[ja] == jb or parents[jb] == ja):
                        continue
                    pairs.append((a, b))
            if ignore_adjacent:
                rng = np.random.default_rng(0)
                qs = [self.random_configuration(rng) for _ in range(64)]
                counts = np.zeros(len(pairs))
                for q in qs:
                    counts += self._colliding(q, pairs)
                pairs = [p for p, c, hit0 in zip(pairs, counts, self._colliding(
                    self.neutral(), pairs)) if c < 0.9 * len(qs) and not hit0]
            self._pairs[ignore_adjacent] = pairs
        return self._pairs[ignore_adjacent]

    def _pair_distances(self, q, pairs: list[tuple[int, int]], below: float):
        """Signed distances [m] of the convex body pairs closer than `below` at q: a list of
        (pair index, distance d, world point of a, world point of b, world normal n a -> b)
        with d = n.(p_b - p_a) (negative: overlap; then p_a, p_b are the deepest points of
        each body inside the other). coal's GJK/EPA on convex shapes; pairs whose bounding
        spheres are `below` apart are skipped without a query."""
        import coal

        if not pairs:
            return []
        q = np.asarray(q, float)
        pin.updateGeometryPlacements(self.model, self._data, self.convex_model,
                                     self._cdata, q)
        rot = np.stack([m.rotation for m in self._cdata.oMg])
        pos = np.stack([m.translation for m in self._cdata.oMg])
        centres = np.einsum("gij,gj->gi", rot, self._aabb_centres) + pos
        pa, pb = np.asarray(pairs).T
        gap = (np.linalg.norm(centres[pa] - centres[pb], axis=1)
               - self._aabb_radii[pa] - self._aabb_radii[pb])
        objs = self.convex_model.geometryObjects
        req = coal.DistanceRequest()
        req.enable_signed_distance = True
        out = []
        for i in np.flatnonzero(gap < below):
            a, b = pairs[i]
            result = coal.DistanceResult()
            d = coal.distance(objs[a].geometry, coal.Transform3s(rot[a], pos[a]),
                              objs[b].geometry, coal.Transform3s(rot[b], pos[b]), req, result)
            if d < below:
                out.append((int(i), float(d), np.array(result.getNearestPoint1()),
                            np.array(result.getNearestPoint2()), np.array(result.normal)))
        return out

    def _frame_pose(self, frame_id: int) -> pin.SE3:
        """World pose of a frame from the joint placements of the last _pair_distances call."""
        frame = self.model.frames[int(frame_id)]
        return self._data.oMi[frame.parentJoint] * frame.placement

    def _colliding(self, q, pairs: list[tuple[int, int]],
                   overlap: float = SELF_COLLISION_TOLERANCE) -> np.ndarray:
        out = np.zeros(len(pairs), bool)
        for i, *_ in self._pair_distances(q, pairs, -float(overlap)):
            out[i] = True
        return out

    def self_contacts(self, q, overlap: float = SELF_COLLISION_TOLERANCE) -> SelfContacts:
        """Body pairs (those `self_collisions` tests) overlapping by more than `overlap` [m]
        at q, from their signed distance (coal GJK/EPA on the convex bodies): for each,
        the frames of the two bodies, the deepest point of each inside the other in its
        frame [m], the world normal n from the first to the second and the signed
        distance d = n.(p_b - p_a) < 0 [m]."""
        pairs = self._collision_pairs(True)
        objs = self.convex_model.geometryObjects
        rows = []
        for i, d, pa, pb, n in self._pair_distances(q, pairs, -float(overlap)):
            a, b = pairs[i]
            fa, fb = objs[a].parentFrame, objs[b].parentFrame
            Ma, Mb = self._frame_pose(fa), self._frame_pose(fb)
            rows.append((fa, Ma.rotation.T @ (pa - Ma.translation), fb,
                         Mb.rotation.T @ (pb - Mb.translation), n, d))
        if not rows:
            return SelfContacts.empty()
        fa, la, fb, lb, n, d = zip(*rows)
        return SelfContacts(np.array(fa), np.array(la), np.array(fb), np.array(lb),
                            np.array(n), np.array(d))

    def self_collisions(self, q, ignore_adjacent: bool = True) -> list[tuple[str, str]]:
        """(link, link) pairs whose convex bodies overlap by more than
        SELF_COLLISION_TOLERANCE at q (signed distance); see `_collision_pairs` for the
        pairs left out."""
        pairs = self._collision_pairs(ignore_adjacent)
        objs = self.convex_model.geometryObjects
        hits = {tuple(sorted((self.model.frames[objs[a].parentFrame].name,
                              self.model.frames[objs[b].parentFrame].name)))
                for (a, b), hit in zip(pairs, self._colliding(q, pairs)) if hit}
        return sorted(hits)
