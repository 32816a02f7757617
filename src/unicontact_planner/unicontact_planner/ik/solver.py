"""Collision-free two-stage inverse kinematics (paper §3.4).

    result = solve_contact_ik(robot, contact_points, contact_normals,
                              object_points, object_normals, IKConfig())

Frames: everything in the model's world frame, i.e. the object frame for a floating hand
(the returned base pose is the palm/root link pose in it) and the robot's root link frame
(MOVO: base_link) for a fixed-base arm. Lengths [m].

Per candidate (assignment, seed; ik/seeds.py, best first; with config.rank_by_penetration
a floating hand's ranking also counts how deep the placed hand sits in the object):
  stage one (ik/stage_one.py): the contact point of each assigned link (first the pad
     centre, ContactSurface.tip_index) to its target, joint limits as QP bounds (with
     config.avoidance_weight, on a floating hand with joints to spare, soft rows also keep the other link
     samples out of the object while reaching); then, for up to `realign_rounds`, the
     contact point moves to the link's surface sample whose outward normal best matches
     the inward contact normal (tangent contact) and stage one re-converges;
  stage two (ik/stage_two.py): fingertips locked, null-space descent of the object
     potential P(l) = n.(l - p) (ik/potential_field.py) until every link sample is outside
     (with config.self_collision_rows, overlapping robot bodies are separated too);
  final self-collision check with coal (robot.self_collisions).
The first candidate passing all three is returned; otherwise the failure that got furthest
(unreachable < joint_limits < collision < self_collision).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from unicontact_perception.errors import InvalidInput, NoIKSolution

from .config import IKConfig
from .kinematics import BoxedLeastSquares, PointKinematics, tangent_bounds
from .seeds import (Candidate, fixed_candidates, floating_candidates,
                    hungarian_assignment, named_poses)
from .stage_one import (ContactTask, StageOneResult, blocked_by_limits,
                        realign_contact_points, stage_one)
from .stage_two import SampleSet, counted_samples, stage_two, thinned
from .potential_field import PotentialField

__all__ = ["IKConfig", "IKResult", "solve_contact_ik", "solve_contact_ik_or_raise", "push_out",
           "PotentialField", "FAILURE_REASONS"]

FAILURE_REASONS = ("unreachable", "joint_limits", "collision", "self_collision")
# push_out counts only the dense samples within this of the object at its start [m]: it
# moves links by millimetres, and the caller re-checks the whole dense surface at its
# result (docs/tuning.md).
PUSH_OUT_BAND = 0.01


@dataclass(frozen=True)
class IKResult:
    """Outcome of solve_contact_ik. Arrays in the world/object frame unless stated.

    q [nq]: configuration (stage two's, or the best reached on failure); base_position [3],
    base_orientation_xyzw [4]: root link pose; joint_positions: every non-fixed joint
    (mimic included); assignment[i]: link touching contact i; link_points [K,3]: the contact
    point in that link's frame; reach_error [K] [m]; max_penetration [m]: deepest counted link
    sample inside the object by the potential field; iterations: (stage one, stage two) of
    the returned attempt; stage_one_q: where stage one ended for it.
    """

    success: bool
    q: np.ndarray
    base_position: np.ndarray
    base_orientation_xyzw: np.ndarray
    joint_positions: dict[str, float]
    assignment: tuple[str, ...]
    link_points: np.ndarray
    reach_error: np.ndarray
    max_penetration: float
    iterations: tuple[int, int]
    time_ms: float
    failure_reason: str | None
    attempts: int
    self_collisions: tuple[tuple[str, str], ...]
    stage_one_q: np.ndarray
    message: str
    # batched search only: the configuration [nq] and link points [K, 3] of its best row
    # that is clear of the object but short of the contacts (what the pipeline's
    # adaptation moves the contacts to), or None
    clear_q: np.ndarray | None = None
    clear_link_points: np.ndarray | None = None
    clear_assignment: tuple[str, ...] = ()

    def raise_for_failure(self) -> None:
        if not self.success:
            raise NoIKSolution(self.message, reason=self.failure_reason,
                               reach_error=self.reach_error.tolist(),
                               max_penetration=self.max_penetration)


_DEFAULT_COLLISIONS: dict[int, tuple[object, frozenset]] = {}


def default_collisions(robot) -> frozenset:
    """Pairs already colliding at robot.neutral(): overlapping URDF collision bodies, ignored
    by the self-collision check (MoveIt setup assistant's 'Default' rule)."""
    entry = _DEFAULT_COLLISIONS.get(id(robot))
    if entry is None or entry[0] is not robot:
        entry = (robot, frozenset(robot.self_collisions(robot.neutral())))
        _DEFAULT_COLLISIONS[id(robot)] = entry
    return entry[1]


def _as_k3(name: str, array) -> np.ndarray:
    a = np.asarray(array, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3 or len(a) == 0:
        raise InvalidInput(f"{name} must be [K,3] with K >= 1, got shape {a.shape}",
                           shape=a.shape)
    if not np.all(np.isfinite(a)):
        raise InvalidInput(f"{name} contains NaN/inf")
    return a


def _validate(robot, contact_points, contact_normals, assignment):
    p = _as_k3("contact_points", contact_points)
    n = _as_k3("contact_normals", contact_normals)
    if n.shape != p.shape:
        raise InvalidInput(f"contact_normals {n.shape} do not match contact_points {p.shape}")
    norms = np.linalg.norm(n, axis=1)
    if np.any(norms < 1e-9):
        raise InvalidInput("contact_normals contain zero vectors")
    if len(p) > len(robot.contact_frames):
        raise InvalidInput(f"{len(p)} contacts but robot {robot.name} has only "
                           f"{len(robot.contact_frames)} contact links",
                           contacts=len(p), contact_frames=list(robot.contact_frames))
    if assignment is not None:
        assignment = list(assignment)
        unknown = [a for a in assignment if a not in robot.contact_frames]
        if len(assignment) != len(p) or unknown or len(set(assignment)) != len(assignment):
            raise InvalidInput("assignment must name K distinct contact frames",
                               assignment=assignment, contact_frames=list(robot.contact_frames))
    return p, n / norms[:, None], assignment


def _body_samples(robot, config: IKConfig) -> tuple[np.ndarray, np.ndarray]:
    """(frame ids, local points) of every avoidance_stride-th robot surface sample."""
    stride = max(1, config.avoidance_stride)
    return robot.link_samples.frame_ids[::stride], robot.link_samples.points[::stride]


def _candidates(robot, kin, contacts, normals, field, config, seed_q, rng, fixed_assignment,
                joint_seeds=()):
    frames = list(robot.contact_frames)
    surfaces = [robot.contact_surfaces[f] for f in frames]
    tip_frames = np.array([s.frame_id for s in surfaces])
    tip_points = np.array([s.points[s.tip_index] for s in surfaces])
    tip_normals = np.array([s.normals[s.tip_index] for s in surfaces])
    max_perm = config.max_permutations
    if robot.floating_base:
        seeds = [robot.clamp(np.asarray(q, dtype=float)) for q in joint_seeds]
        seeds.append(robot.mid_configuration())
        if seed_q is not None:
            seeds.insert(0, robot.clamp(np.asarray(seed_q, dtype=float)))
        cands = floating_candidates(robot, kin, seeds, tip_frames, tip_points,
                                    tip_normals, contacts, normals, field.points.mean(axis=0),
                                    max_perm, config.roll_angles,
                                    config.max_attempts if fixed_assignment is None else 10**6,
                                    field=field if config.rank_by_penetration else None,
                                    body_samples=(_body_samples(robot, config)
                                                  if config.rank_by_penetration else None))
    else:
        seeds = [robot.clamp(np.asarray(seed_q, dtype=float))] if seed_q is not None else []
        seeds += [robot.clamp(np.asarray(q, dtype=float)) for q in joint_seeds]
        seeds += named_poses(robot) + [robot.mid_configuration()]
        seeds += [robot.random_configuration(rng) for _ in range(config.random_seeds)]
        cands = fixed_candidates(robot, kin, seeds, tip_frames, tip_points, tip_normals,
                                 contacts, normals, max_perm)
    if seed_q is not None and robot.floating_base:
        # the given state as it is (warm start of a refinement loop), best assignment there
        kin.update(np.asarray(seed_q, dtype=float))
        tips = kin.positions(tip_frames, tip_points)
        sigma = hungarian_assignment(np.linalg.norm(contacts[:, None] - tips[None], axis=2))
        cands.insert(0, Candidate(-1.0, sigma, np.asarray(seed_q, dtype=float).copy()))
    if fixed_assignment is not None:
        wanted = tuple(frames.index(a) for a in fixed_assignment)
        cands = [c for c in cands if c.assignment == wanted] or [
            Candidate(c.cost, wanted, c.q) for c in cands]
    # drop repeats of the same (assignment, seed)
    seen, out = set(), []
    for c in cands:
        key = (c.assignment, np.round(c.q, 6).tobytes())
        if key not in seen:
            seen.add(key)
            out.append(c)
    return out, tip_frames, tip_points, tip_normals


@dataclass(frozen=True)
class _Attempt:
    """One candidate's outcome. Attempts compare by (rank, quality), higher is better:
    rank 0 unreachable, 2 collision, 3 self-collision, 4 success; quality orders within a
    rank (minus the worst reach error, the deepest violation, or the colliding pairs)."""

    rank: int
    quality: float
    reason: str | None           # FAILURE_REASONS entry, None on success
    q: np.ndarray                # [nq] where the attempt ended
    stage_one_q: np.ndarray      # [nq] where stage one ended
    reach_error: np.ndarray      # [K] [m]
    max_penetration: float       # [m]; nan where stage two did not run
    iterations: tuple[int, int]  # (stage one, stage two)
    task: ContactTask
    assignment: list[int]        # contact i -> index into robot.contact_frames
    self_collisions: tuple[tuple[str, str], ...] = ()

    @property
    def key(self) -> tuple[int, float]:
        return self.rank, self.quality


@dataclass(frozen=True)
class _Search:
    """What every candidate of one solve_contact_ik call shares."""

    robot: object
    kin: PointKinematics
    solver: BoxedLeastSquares
    bounds: object
    field: PotentialField
    config: IKConfig
    tips: tuple[np.ndarray, np.ndarray, np.ndarray]  # frame ids, points, normals [K_robot]
    contacts: np.ndarray         # [K, 3] targets [m]
    normals: np.ndarray          # [K, 3] inward unit
    avoiding: bool               # stage one keeps link samples out of the object
    ignored: frozenset           # self-collision pairs ignored (default collisions)


def solve_contact_ik(robot, contact_points, contact_normals, object_points=None,
                     object_normals=None, config: IKConfig | None = None, seed_q=None,
                     rng: np.random.Generator | None = None, *,
                     field: PotentialField | None = None,
                     assignment: Sequence[str] | None = None,
                     joint_seeds: Sequence[np.ndarray] = ()) -> IKResult:
    """Two-stage collision-free IK; returns an IKResult (success or a named failure).

    contact_points [K,3] / contact_normals [K,3] (inward): targets in the world frame [m];
    object_points [N,3] / object_normals [N,3] (inward): the object cloud, or pass a
    prebuilt `field` (PotentialField) to reuse its KD-tree; seed_q [nq]: current state;
    rng: random fixed-base seeds (default: seeded 0, deterministic); assignment: force the
    link of each contact; joint_seeds: further configurations [nq] whose joint values seed
    the search (e.g. hand_templates.best_templates; a floating base's pose in them is
    replaced by the rigid fit onto the contacts). Raises InvalidInput on malformed input.
    """
    start = time.perf_counter()
    config = config or IKConfig()
    rng = rng if rng is not None else np.random.default_rng(0)
    contacts, normals, fixed_assignment = _validate(robot, contact_points, contact_normals,
                                                    assignment)
    if field is None:
        if object_points is None or object_normals is None:
            raise InvalidInput("give object_points and object_normals, or a field")
        field = PotentialField(object_points, object_normals)
    if seed_q is not None and np.asarray(seed_q).shape != (robot.model.nq,):
        raise InvalidInput(f"seed_q must have shape ({robot.model.nq},)",
                           shape=np.asarray(seed_q).shape)
    kin = PointKinematics(robot.model)
    cands, tip_frames, tip_points, tip_normals = _candidates(
        robot, kin, contacts, normals, field, config, seed_q, rng, fixed_assignment,
        joint_seeds)
    search = _Search(
        robot=robot, kin=kin, solver=BoxedLeastSquares(robot.model.nv),
        bounds=tangent_bounds(robot.model, robot.lower, robot.upper, config.joint_step,
                              config.base_translation_step, config.base_rotation_step),
        field=field, config=config, tips=(tip_frames, tip_points, tip_normals),
        contacts=contacts, normals=normals,
        # Avoidance while reaching needs joints to spare once the contacts are held; it was
        # measured on floating hands only (a fixed-base arm's many seeds vary its pose).
        avoiding=(config.avoidance_weight > 0 and robot.floating_base
                  and robot.model.nv - 3 * len(contacts) >= config.avoidance_min_redundancy),
        ignored=default_collisions(robot) if config.check_self_collision else frozenset())
    best: _Attempt | None = None
    attempts = 0
    for cand in cands[:config.max_attempts]:
        if attempts and time.perf_counter() - start > config.time_budget_s:
            break
        attempts += 1
        outcome = _attempt(search, cand)
        if best is None or outcome.key > best.key:
            best = outcome
        if outcome.reason is None:
            break
    return _result(search, best, attempts, start)


def _attempt(s: _Search, cand: Candidate) -> _Attempt:
    """Stage one (with realignment rounds), then stage two and the self-collision check,
    from one candidate (assignment, seed)."""
    robot, config = s.robot, s.config
    frames = list(robot.contact_frames)
    sigma = list(cand.assignment)
    tip_frames, tip_points, tip_normals = s.tips
    task = ContactTask(frame_ids=tip_frames[sigma], link_points=tip_points[sigma],
                       link_normals=tip_normals[sigma], targets=s.contacts,
                       target_normals=s.normals)
    avoid = ((s.field, thinned(counted_samples(robot.link_samples, task, config),
                               config.avoidance_stride))
             if s.avoiding else None)
    one = stage_one(robot, s.kin, s.solver, s.bounds, task, cand.q, config, avoid=avoid)
    for _ in range(config.realign_rounds if one.reached else 0):
        moved = realign_contact_points(s.kin, task, one.q,
                                       [robot.contact_surfaces[frames[j]] for j in sigma])
        if moved is None:
            break
        again = stage_one(robot, s.kin, s.solver, s.bounds, moved, one.q, config,
                          avoid=avoid if config.avoid_while_realigning else None)
        if not again.reached:
            break
        task, one = moved, StageOneResult(again.q, again.reach_error,
                                          one.iterations + again.iterations, True)
    if not one.reached:
        return _Attempt(0, -float(one.reach_error.max()), "unreachable", one.q, one.q,
                        one.reach_error, np.nan, (one.iterations, 0), task, sigma)
    samples = counted_samples(robot.link_samples, task, config)
    two = stage_two(robot, s.kin, s.bounds, s.field, task, samples, one.q, config)
    reached = bool(two.reach_error.max() < config.reach_tolerance)
    common = dict(q=two.q, stage_one_q=one.q, reach_error=two.reach_error,
                  max_penetration=two.max_penetration,
                  iterations=(one.iterations, two.iterations), task=task, assignment=sigma)
    if not reached or not two.clear:
        return _Attempt(2, -two.max_violation, "collision", **common)
    pairs: tuple = ()
    if config.check_self_collision:
        pairs = tuple(p for p in robot.self_collisions(two.q) if p not in s.ignored)
    if pairs:
        return _Attempt(3, -len(pairs), "self_collision", self_collisions=pairs, **common)
    return _Attempt(4, 0.0, None, **common)


def _result(s: _Search, best: _Attempt, attempts: int, start: float) -> IKResult:
    """The IKResult of the best attempt (its failure named: joint limits where they are
    what blocks the reach; penetration computed where stage two did not run)."""
    robot, config = s.robot, s.config
    reason, q, reach, pen = best.reason, best.q, best.reach_error, best.max_penetration
    if reason == "unreachable" and blocked_by_limits(robot, s.kin, s.solver, s.bounds,
                                                     best.task, q, config):
        reason = "joint_limits"
    if np.isnan(pen):
        s.kin.update(q)
        samples = counted_samples(robot.link_samples, best.task, config)
        pen = s.field.penetration(s.kin.positions(samples.frame_ids, samples.points))
    pairs = best.self_collisions
    messages = {
        None: "ok",
        "unreachable": f"contacts not reached: worst error {reach.max() * 1e3:.2f} mm",
        "joint_limits": "contacts reachable only beyond the joint limits "
                        f"(worst error {reach.max() * 1e3:.2f} mm within them)",
        "collision": f"could not move the robot out of the object (penetration "
                     f"{pen * 1e3:.2f} mm, reach error {reach.max() * 1e3:.2f} mm)",
        "self_collision": f"self-collision between {', '.join('/'.join(p) for p in pairs)}",
    }
    position, orientation = robot.base_pose(q)
    frames = list(robot.contact_frames)
    return IKResult(
        success=reason is None, q=q, base_position=np.asarray(position, dtype=float),
        base_orientation_xyzw=np.asarray(orientation, dtype=float),
        joint_positions=robot.joint_positions(q),
        assignment=tuple(frames[j] for j in best.assignment),
        link_points=best.task.link_points.copy(),
        reach_error=reach, max_penetration=float(pen), iterations=best.iterations,
        time_ms=(time.perf_counter() - start) * 1e3, failure_reason=reason,
        attempts=attempts, self_collisions=tuple(pairs), stage_one_q=best.stage_one_q,
        message=messages[reason])


def push_out(robot, result: IKResult, contact_points, contact_normals, field: PotentialField,
             link_samples, config: IKConfig | None = None) -> IKResult | None:
    """Stage two again from a solved result, over another (denser) set of link samples
    (robots.LinkSamples; those within PUSH_OUT_BAND of the object), the contacts held.
    The result with the new configuration when it keeps every contact within reach and
    passes the self-collision check, else None."""
    config = config or IKConfig()
    surfaces = [robot.contact_surfaces[name] for name in result.assignment]
    frame_ids = np.array([s.frame_id for s in surfaces])
    link_normals = []
    for s, point in zip(surfaces, result.link_points):
        link_normals.append(s.normals[int(np.argmin(np.linalg.norm(s.points - point, axis=1)))])
    task = ContactTask(frame_ids=frame_ids, link_points=np.asarray(result.link_points),
                       link_normals=np.array(link_normals),
                       targets=np.asarray(contact_points, float),
                       target_normals=np.asarray(contact_normals, float))
    kin = PointKinematics(robot.model)
    bounds = tangent_bounds(robot.model, robot.lower, robot.upper, config.joint_step,
                            config.base_translation_step, config.base_rotation_step)
    samples = counted_samples(link_samples, task, config)
    kin.update(result.q, jacobians=False)
    depth = field.evaluate(kin.positions(samples.frame_ids, samples.points)).potential
    near = depth > -PUSH_OUT_BAND   # the rest cannot reach the object in a push-out
    samples = SampleSet(samples.frame_ids[near], samples.points[near], samples.clearance[near])
    two = stage_two(robot, kin, bounds, field, task, samples, result.q, config)
    if not two.clear or two.reach_error.max() >= config.reach_tolerance:
        return None
    if config.check_self_collision:
        ignored = default_collisions(robot)
        if any(p not in ignored for p in robot.self_collisions(two.q)):
            return None
    position, orientation = robot.base_pose(two.q)
    return IKResult(
        success=True, q=two.q, base_position=np.asarray(position, dtype=float),
        base_orientation_xyzw=np.asarray(orientation, dtype=float),
        joint_positions=robot.joint_positions(two.q), assignment=result.assignment,
        link_points=result.link_points, reach_error=two.reach_error,
        max_penetration=two.max_penetration,
        iterations=(result.iterations[0], result.iterations[1] + two.iterations),
        time_ms=result.time_ms, failure_reason=None, attempts=result.attempts,
        self_collisions=(), stage_one_q=result.stage_one_q, message="ok")


def solve_contact_ik_or_raise(*args, **kwargs) -> IKResult:
    """solve_contact_ik that raises NoIKSolution (details['reason']) on failure."""
    result = solve_contact_ik(*args, **kwargs)
    result.raise_for_failure()
    return result
