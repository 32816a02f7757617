"""Bounds every request is checked against before work starts (issue #23).

One place for the sizes that decide a request's memory and time, so that a careless
caller (K = 255, S = 10000, a 6 M-point cloud, a 500 MB data field) is refused at once
with INVALID_INPUT naming the limit, instead of allocating until the process dies:

  MAX_CONTACTS       K, contacts per request (and K <= the robot's contact frames)
  MAX_REGIONS        S, contact regions (region subsets are int64 bitmasks: 62 bits used)
  MAX_REGION_SETS    C(S+K-1, K), the multisets of K of S regions enumerated
  MAX_CLOUD_POINTS   height * width of a PointCloud2 decoded
  MAX_CLOUD_BYTES    bytes of a PointCloud2's data decoded

Memory by construction (docs/architecture.md, "Request bounds"): decoding copies at most
the fields asked for, <= 6 float64 columns of MAX_CLOUD_POINTS (144 MB) next to the
message itself (<= MAX_CLOUD_BYTES); the pipeline subsamples to its max_points before
any per-point structure; region sets hold O(MAX_REGION_SETS * K) integers and compute
their margins in chunks. tests/perception/test_request_bounds.py measures the peak of
the largest allowed request in a subprocess against 2 GB.

Each check raises InvalidInput with `limit` (the constant's name), `value` and `maximum`
in its details.
"""

from __future__ import annotations

import math

from .errors import InvalidInput

MAX_CONTACTS = 8
MAX_REGIONS = 62
MAX_REGION_SETS = 200_000
# Above a Kinect v2 full-HD frame (1920 x 1080 = 2.07 M points); 3 M x 48 B (float64
# x y z + normals, the planner nodes' layout) = 144 MB.
MAX_CLOUD_POINTS = 3_000_000
MAX_CLOUD_BYTES = 256 * 2 ** 20


def _refuse(what: str, value: int, maximum: int, limit: str, hint: str = "") -> None:
    raise InvalidInput(f"{what} = {value} exceeds the limit {limit} = {maximum}"
                       + (f" ({hint})" if hint else ""),
                       limit=limit, value=int(value), maximum=int(maximum))


def check_contacts(num_contacts: int, contact_frames: int | None = None) -> int:
    """K in [1, MAX_CONTACTS] and, when the robot is known, <= its contact frames."""
    K = int(num_contacts)
    if K < 1:
        raise InvalidInput(f"number of contacts K must be >= 1, got {K}", K=K)
    if K > MAX_CONTACTS:
        _refuse("number of contacts K", K, MAX_CONTACTS, "MAX_CONTACTS")
    if contact_frames is not None and K > int(contact_frames):
        raise InvalidInput(f"number of contacts K = {K} exceeds the limit contact_frames = "
                           f"{contact_frames} (one contact per frame of the robot)",
                           limit="contact_frames", value=K, maximum=int(contact_frames))
    return K


def check_regions(num_regions: int) -> int:
    """S in [1, MAX_REGIONS]."""
    S = int(num_regions)
    if S < 1:
        raise InvalidInput(f"number of regions S must be >= 1, got {S}", S=S)
    if S > MAX_REGIONS:
        _refuse("number of regions S", S, MAX_REGIONS, "MAX_REGIONS")
    return S


def region_set_count(num_regions: int, num_contacts: int) -> int:
    """C(S+K-1, K): multisets of K region ids out of S (exact integer, no overflow)."""
    return math.comb(int(num_regions) + int(num_contacts) - 1, int(num_contacts))


def check_region_sets(num_regions: int, num_contacts: int,
                      maximum: int = MAX_REGION_SETS) -> int:
    """The number of region sets C(S+K-1, K) if <= maximum (default MAX_REGION_SETS)."""
    count = region_set_count(num_regions, num_contacts)
    if count > maximum:
        name = "MAX_REGION_SETS" if maximum == MAX_REGION_SETS else "max_sets"
        _refuse(f"region sets C(S+K-1, K) for S={num_regions}, K={num_contacts}", count,
                maximum, name, "fewer regions or contacts")
    return count


def check_cloud_size(height: int, width: int, data_bytes: int,
                     max_points: int = MAX_CLOUD_POINTS,
                     max_bytes: int = MAX_CLOUD_BYTES) -> None:
    """A cloud message's declared points and its data's bytes, before decoding."""
    points = int(height) * int(width)
    if points > max_points:
        _refuse(f"cloud points (height {height} x width {width})", points, max_points,
                "MAX_CLOUD_POINTS", "downsample it first")
    if int(data_bytes) > max_bytes:
        _refuse("cloud data bytes", int(data_bytes), max_bytes, "MAX_CLOUD_BYTES",
                "downsample it first")
