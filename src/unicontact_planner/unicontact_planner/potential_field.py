"""Object potential field of the collision-free IK (paper §3.4, stage two): a signed
distance read from the object cloud, P(l) > 0 inside the object, < 0 outside, |P| the
distance to the surface near it [m].

The paper's P(l) = n_p . (l - p) (p the cloud point nearest to l, n_p its inward normal)
reads the plane of one sample. Near an edge that plane is often the wrong one: above a
box's top face, next to an edge, the nearest sample can lie on the side face, whose plane
says "inside" by the distance to that face; inside a concave crease the nearest sample can
lie on the other face, whose plane says "outside"; next to a wall thinner than the sample
spacing it can lie on the far face. This field reads the local surface as a Boolean
combination of the planes of its sheets instead (a polyhedral cell model):

  Sheets (built once per cloud). Among each sample's SHEET_NEIGHBOURS nearest samples,
  those whose normals agree with its own within SHEET_ANGLE and that lie near its plane
  form its own sheet; the nearest remaining sample starts the next sheet, and so on, up to
  MAX_SHEETS sheets, each represented by the plane of its first sample. Two sheets are
  mutually convex when the centroid of each one's members lies clearly behind (inside)
  the other's plane, as across a convex edge or a thin wall; otherwise (a concave crease,
  a step between parallel faces) they are not.

  Reading. With the sample nearest to l as anchor, the solid near it is the union over
  its sheets s of the intersection of the half-spaces of s and of the sheets convex to s:
      P(l) = max_s min_{t convex to s} P_t(l),   P_t(l) = n_t . (l - p_t).
  At a convex edge (all sheets mutually convex) this is the min of the face planes, at a
  concave crease the max, a thin wall is the slab between its two faces. On one smooth
  sheet it is the paper's reading. Outside a convex edge, where the nearest surface point
  is on the edge itself, P is the distance to the edge line (the face planes alone would
  read the point nearer than it is).

  Single views. A cloud that does not sample a closed surface (its mean unit normal is
  not near zero, is_closed_cloud) is taken to be one camera view, seen from about minus
  its mean inward normal. Space behind the visible surface was not seen and must not
  read as free: the sample nearest to l in the image plane (within VIEW_IMAGE_RADIUS
  image spacings) is a second anchor, and P is the larger of the two anchors' readings;
  and the looked-up region reaches without bound away from the camera. So a point behind
  the visible surface reads at least as deep as that surface's local cells put it, even
  where its nearest sample in space lies on another part of the view or far away.

Why this rule (numbers in docs/potential_field.md, from `unicontact bench field` on the
dev objects only): on closed clouds the nearest-point reading, even with Hoppe et al.'s
validity test, reads points outside near edges as deeper than the acceptance depth and
points inside creases as free; implicit MLS (Kolluri 2008) averages the planes of both
faces, which halves that error at edges but does not remove it and adds error on smooth
faces; the generalized winding number (Barill et al. 2018) for the sign is right far from
the surface but not within about a sample spacing of it, where acceptance is decided,
and costs O(N) per query. The cell rule has no length scale of its own (it works on the
cloud's spacing through its neighbours) and costs one k=1 KD-tree query per anchor, as
the paper's reading. On views most of the gain is the second anchor and the region
behind the view.

Known limits: a point deeper than about the sheet neighbourhood's radius inside a
non-convex union can see only some of the sheets that bound it (rare, and rarer than the
nearest-point reading's errors there); on a view the camera direction is only estimated
from the normals (off by up to tens of degrees when few faces are visible), and faces the
camera did not see are extrapolated from the visible ones, so a point beside a view's
silhouette below the plane of a visible face reads as inside (the conservative error).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from unicontact_perception.errors import InvalidInput

SHEET_NEIGHBOURS = 24                    # samples that describe the surface near each one
MAX_SHEETS = 5                           # sheets kept per sample (a corner has 3)
SHEET_ANGLE = np.radians(30.0)           # normals closer than this: the same sheet
VIEW_IMAGE_RADIUS = 3.0                  # image-plane anchor within this x image spacing
CLOSED_MEAN_NORMAL = 0.2                 # |mean unit normal| below this: a closed cloud
CONVEX_MARGIN = 0.1                      # convexity test's margin (see _build_sheets)
_PARALLEL_COS = 0.98                     # sheets this parallel form no edge


def is_closed_cloud(normals: np.ndarray) -> bool:
    """Whether unit normals [N,3] look like samples of a whole closed surface: their mean
    is near zero (the integral of n dA over a closed surface is zero; a single view's mean
    unit normal is ~0.5-0.8 long, all its normals facing the camera)."""
    return bool(np.linalg.norm(np.mean(normals, axis=0)) < CLOSED_MEAN_NORMAL)


@dataclass(frozen=True)
class FieldValues:
    """Potential of a set of query points.

    potential: [L] P(l) [m] (> 0 inside the object); normals: [L,3] inward unit normal,
    the direction in which P grows (the plane that decides P, or toward the edge outside a
    convex edge; object frame); evaluated: [L] bool, False where the point lies outside the
    cloud's bounding box grown by `reach` (and on a view outside the box behind it too:
    PotentialField; its potential is then set to -reach, i.e. far).
    """

    potential: np.ndarray
    normals: np.ndarray
    evaluated: np.ndarray


@dataclass(frozen=True)
class _Sheets:
    """Per-sample cell model: plane normals [N,S,3] (inward) and offsets [N,S] (P = n . l -
    offset), convex [N,S] uint8 bit masks (bit t of row s: sheets s and t mutually convex;
    always set for t = s), the cosines between the sheets' normals [N,S,S] and the number
    of sheets [N] (sheets beyond it repeat sheet 0)."""

    normals: np.ndarray
    offsets: np.ndarray
    convex: np.ndarray
    cosines: np.ndarray
    count: np.ndarray


def _build_sheets(points: np.ndarray, normals: np.ndarray, tree: cKDTree) -> _Sheets:
    """The sheets of every sample (module doc), vectorised over the samples (after the own
    sheet, only over those with neighbours left: samples near features)."""
    n = len(points)
    k = min(SHEET_NEIGHBOURS, n)
    neighbours = tree.query(points, k=k)[1].reshape(n, k)
    nb_normals, nb_points = normals[neighbours], points[neighbours]
    # On a smooth sheet whose normals turn by at most SHEET_ANGLE, a chord leaves either
    # end's tangent plane by at most half that angle; farther off is a parallel step.
    cos_angle, tan_sq = np.cos(SHEET_ANGLE), np.tan(0.5 * SHEET_ANGLE) ** 2

    def same_sheet(rows: np.ndarray, rep: np.ndarray) -> np.ndarray:
        """[R,k]: which neighbours of samples `rows` lie on the sheet of samples `rep`."""
        offset = nb_points[rows] - points[rep][:, None]
        chord_sq = tan_sq * np.einsum("rkc,rkc->rk", offset, offset) + 1e-24
        return ((np.einsum("rkc,rc->rk", nb_normals[rows], normals[rep]) >= cos_angle)
                & (np.einsum("rkc,rc->rk", offset, normals[rep]) ** 2 <= chord_sq)
                & (np.einsum("rkc,rkc->rk", offset, nb_normals[rows]) ** 2 <= chord_sq))

    everyone = np.arange(n)
    assigned = same_sheet(everyone, everyone)
    assigned[everyone, 0] |= neighbours[:, 0] == everyone
    label = np.where(assigned, 0, -1)                    # sheet of each neighbour
    reps = [everyone.copy()]                             # sheet 0: the sample itself
    count = np.ones(n, dtype=np.intp)
    for s in range(1, MAX_SHEETS):
        rows = np.flatnonzero(~assigned.all(axis=1))
        if not len(rows):
            break
        first = np.argmax(~assigned[rows], axis=1)       # nearest sample not yet in a sheet
        rep = everyone.copy()                            # padding repeats sheet 0
        rep[rows] = neighbours[rows, first]
        reps.append(rep)
        count[rows] += 1
        joined = same_sheet(rows, rep[rows]) & ~assigned[rows]
        joined[np.arange(len(rows)), first] = True
        label[rows] = np.where(joined, s, label[rows])
        assigned[rows] |= joined
    rep = np.stack(reps, axis=1)                         # [N,S]
    sheets = rep.shape[1]
    rn, rp = normals[rep], points[rep]
    offsets = np.einsum("nsc,nsc->ns", rn, rp)
    # Sheets a and b are convex when each one's centroid (of its members among the
    # neighbours: steadier than one sample near the edge) lies behind the other's plane,
    # clearly: (n_a - n_b) . (c_b - c_a) >= CONVEX_MARGIN |c_b - c_a|. At a convex edge
    # whose normals turn by phi the ratio is sin(phi) to 2 sin(phi / 2), >= 0.5 between
    # sheets (phi >= SHEET_ANGLE); parallel sheets (a step) give zero, and are joined.
    member = (label[:, None, :] == np.arange(sheets)[None, :, None]).astype(float)
    size = np.maximum(member.sum(axis=2), 1.0)
    centroid = np.einsum("nsk,nkc->nsc", member, nb_points) / size[:, :, None]
    behind = (np.einsum("nac,nbc->nab", rn, centroid)
              - np.einsum("nac,nac->na", rn, centroid)[:, :, None])   # n_a . (c_b - c_a)
    apart = np.linalg.norm(centroid[:, None] - centroid[:, :, None], axis=3)
    convex = (behind + behind.transpose(0, 2, 1)) >= CONVEX_MARGIN * apart
    padding = np.arange(sheets)[None, :] >= count[:, None]          # [N,S]: repeats sheet 0
    convex = np.where(padding[:, :, None], convex[:, :1, :], convex)
    convex = np.where(padding[:, None, :], convex[:, :, :1], convex)
    convex[:, np.arange(sheets), np.arange(sheets)] = True
    bits = (convex.astype(np.uint8) << np.arange(sheets, dtype=np.uint8)).sum(axis=2)
    cosines = np.einsum("nac,nbc->nab", rn, rn)
    return _Sheets(rn, offsets, bits.astype(np.uint8), cosines, count)


class PotentialField:
    """Signed distance of query points to an object cloud with inward normals (module doc).

    points: [N,3] object surface points [m]; normals: [N,3] inward normals (normalised here).
    `reach` [m]: query points farther than this outside the cloud's axis-aligned bounding box
    are not looked up (they cannot be inside nor within `reach` of the surface); on a
    view, neither are those outside a second box, aligned with the image and reaching
    without bound away from the camera (what lies behind the visible surface was not seen).
    closed: whether the cloud samples a whole closed surface (None: decided by
    is_closed_cloud); an open cloud is read as one camera view (module doc).
    """

    def __init__(self, points: np.ndarray, normals: np.ndarray, reach: float = 0.02,
                 closed: bool | None = None) -> None:
        points = np.asarray(points, dtype=float)
        normals = np.asarray(normals, dtype=float)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
            raise InvalidInput(f"object cloud must be [N,3] with N >= 1, got {points.shape}",
                               shape=points.shape)
        if normals.shape != points.shape:
            raise InvalidInput(f"object normals {normals.shape} do not match points "
                               f"{points.shape}", points=points.shape, normals=normals.shape)
        if not (np.all(np.isfinite(points)) and np.all(np.isfinite(normals))):
            raise InvalidInput("object cloud or normals contain NaN/inf")
        norms = np.linalg.norm(normals, axis=1)
        if np.any(norms < 1e-9):
            raise InvalidInput("object normals contain zero vectors",
                               count=int(np.sum(norms < 1e-9)))
        if not reach > 0:
            raise InvalidInput(f"reach must be > 0, got {reach}", reach=reach)
        self.points = points
        self.normals = normals / norms[:, None]
        self.reach = float(reach)
        self.box_lower = points.min(axis=0) - reach
        self.box_upper = points.max(axis=0) + reach
        self.tree = cKDTree(points)
        self.closed = is_closed_cloud(self.normals) if closed is None else bool(closed)
        self._sheets = _build_sheets(points, self.normals, self.tree)
        self._image = None         # (projection [3,2], image tree, radius [m]) of a view
        self._view_frame = None    # [3,3] columns: image axes, toward the camera
        mean_inward = self.normals.mean(axis=0)
        if not self.closed and np.linalg.norm(mean_inward) >= CLOSED_MEAN_NORMAL \
                and len(points) > 1:
            to_camera = -mean_inward / np.linalg.norm(mean_inward)
            helper = np.eye(3)[int(np.argmin(np.abs(to_camera)))]
            e1 = np.cross(to_camera, helper)
            e1 /= np.linalg.norm(e1)
            projection = np.stack([e1, np.cross(to_camera, e1)], axis=1)
            image = points @ projection
            image_tree = cKDTree(image)
            spacing = float(np.median(image_tree.query(image, k=2)[0][:, 1]))
            self._image = (projection, image_tree, VIEW_IMAGE_RADIUS * spacing)
            # Unseen space is not free: a second looked-up box, aligned with the image,
            # reaches without bound away from the camera.
            self._view_frame = np.column_stack([projection, to_camera])
            in_view = points @ self._view_frame
            self._view_lower = in_view.min(axis=0) - reach
            self._view_lower[2] = -np.inf
            self._view_upper = in_view.max(axis=0) + reach

    def _cells(self, query: np.ndarray, anchor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """max over the anchor's sheets s of min over the sheets convex to s (module doc):
        potential [L] and inward normals [L,3] of queries [L,3] with anchors [L]."""
        sh = self._sheets
        gradient = sh.normals[anchor, 0]
        value = np.einsum("lc,lc->l", gradient, query) - sh.offsets[anchor, 0]
        featured = np.flatnonzero(sh.count[anchor] > 1)   # anchors on one sheet: its plane
        if len(featured):
            value[featured], gradient[featured] = self._combine(query[featured],
                                                                anchor[featured])
        return value, gradient

    def _combine(self, query: np.ndarray, anchor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """_cells for anchors with more than one sheet."""
        sh = self._sheets
        count = int(sh.count[anchor].max())
        normals = sh.normals[anchor, :count]                              # [L,S,3]
        planes = np.einsum("lsc,lc->ls", normals, query) - sh.offsets[anchor, :count]
        convex = ((sh.convex[anchor, :count, None] >> np.arange(count, dtype=np.uint8))
                  & 1).astype(bool)                                       # [L,S,S]
        rows = np.arange(len(query))
        best = np.full(len(query), -np.inf)
        active = np.zeros(len(query), dtype=np.intp)      # the plane that decides
        cell = np.zeros(len(query), dtype=np.intp)        # the sheet whose cell decides
        for s in range(count):
            bounded = np.where(convex[:, s], planes, np.inf)
            at = np.argmin(bounded, axis=1)
            low = bounded[rows, at]
            higher = low > best
            best = np.where(higher, low, best)
            active = np.where(higher, at, active)
            cell = np.where(higher, s, cell)
        gradient = normals[rows, active]
        outside = np.flatnonzero(best < 0)
        if len(outside):
            self._edge_distance(planes[outside],
                                convex[outside, cell[outside]] & convex[outside, active[outside]],
                                sh.cosines[anchor[outside], active[outside], :count],
                                normals[outside], active[outside], best, gradient, outside)
        return best, gradient

    @staticmethod
    def _edge_distance(planes, partners, cosines, normals, active, best, gradient,
                       which) -> None:
        """Outside a convex edge, where the nearest surface point is on the edge line (the
        foot on each face plane lies outside the other face), the distance to that line
        replaces the face distance. For outside queries `which` [W] of best [L] and
        gradient [L,3] (updated in place): their planes [W,S], partners [W,S] (sheets convex
        to the deciding cell's sheet and to the active plane), cosines [W,S] to the active
        plane, sheet normals [W,S,3] and active plane [W]."""
        rows = np.arange(len(which))
        candidates = np.where(partners & (cosines < _PARALLEL_COS), planes, np.inf)
        b = np.argmin(candidates, axis=1)
        p_a, p_b, c = best[which], candidates[rows, b], cosines[rows, b]
        with np.errstate(invalid="ignore"):   # no partner: p_b = inf
            edge = (p_b < 0) & (p_b - c * p_a < 0) & (p_a - c * p_b < 0)
        if not edge.any():
            return
        pa, pb, cc = p_a[edge], p_b[edge], c[edge]
        alpha = (pa - cc * pb) / (1 - cc ** 2)
        beta = (pb - cc * pa) / (1 - cc ** 2)
        w = (alpha[:, None] * normals[rows[edge], active[edge]]
             + beta[:, None] * normals[rows[edge], b[edge]])       # from the edge to l
        length = np.linalg.norm(w, axis=1)
        best[which[edge]] = -length
        gradient[which[edge]] = -w / np.maximum(length, 1e-15)[:, None]

    def evaluate(self, query: np.ndarray) -> FieldValues:
        """Potential of query points [L,3] (object frame) [m]."""
        query = np.asarray(query, dtype=float)
        in_box = np.all((query >= self.box_lower) & (query <= self.box_upper), axis=1)
        potential = np.full(len(query), -self.reach)
        normals = np.zeros_like(query)
        evaluated, spatial = in_box, in_box
        covered = np.zeros(0, dtype=np.intp)
        if self._image is not None:   # a view: the image-plane anchor (module doc)
            projection, image_tree, radius = self._image
            framed = query @ self._view_frame
            behind = np.all((framed >= self._view_lower) & (framed <= self._view_upper), axis=1)
            evaluated = in_box | behind
            candidates = np.flatnonzero(behind)
            distance, image_anchor = image_tree.query(framed[candidates, :2])
            near = distance <= radius
            covered, image_anchor = candidates[near], image_anchor[near]
            # Behind the box but beside the image of the cloud (the view direction is only
            # estimated): the spatial anchor reads it (the visible planes extended).
            spatial = in_box.copy()
            spatial[candidates[~near]] = True
        spatial = np.flatnonzero(spatial)
        if len(spatial):
            potential[spatial], normals[spatial] = self._cells(
                query[spatial], self.tree.query(query[spatial])[1])
        if len(covered):
            value, gradient = self._cells(query[covered], image_anchor)
            deeper = value > potential[covered]
            potential[covered[deeper]] = value[deeper]
            normals[covered[deeper]] = gradient[deeper]
        return FieldValues(potential=potential, normals=normals, evaluated=evaluated)

    def penetration(self, query: np.ndarray) -> float:
        """Deepest penetration max(0, max P) over query points [L,3] [m]."""
        if len(query) == 0:
            return 0.0
        return max(0.0, float(np.max(self.evaluate(query).potential)))
