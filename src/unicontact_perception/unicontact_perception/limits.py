"""Bounds every request is checked against before work starts (issue #23).

One place for the sizes that decide a request's memory and time, so that a careless
caller (K = 255, S = 10000, a 6 M-point cloud, a 500 MB data field) is refused at once
with INVALID_INPUT naming the limit, instead of allocating until the process dies:

  MAX_CONTACTS       K, contacts per request (and K <= the robot's contact frames)
  MAX_REGIONS        S, contact regions (region subsets are int64 bitmasks: 62 bits used)
  MAX_REGION_SETS    C(S+K-1, K), the multisets of K of S regions enumerated
  MAX_CLOUD_POINTS   height * width of a PointCloud2 decoded
  MAX_CLOUD_BYTES    bytes of a PointCloud2's data decoded

Memory by construction (docs/architecture.md, "Request bounds"): `request_memory_bound`
adds up, from these constants, the bytes one request can hold at its peak: its cloud
message (<= MAX_CLOUD_BYTES) and read_fields' contiguous copy of padded rows, the decoded
columns (DECODE_BYTES_PER_POINT per declared point: field copies, float64 stacks, the
finite-row selection and the ObjectCloud), the region-set tables (REGION_SET_BYTES per
set and contact) and one margin chunk ([MARGIN_CHUNK, K, probes] float64, twice), and
the pipeline's per-point structures on its subsample of max_points. With a process
baseline below PROCESS_BASELINE_BYTES that stays under REQUEST_MEMORY_LIMIT (2 GB);
tests/perception/test_request_bounds.py checks the sum and measures the largest allowed
request in a subprocess against it. Concurrent requests add theirs (workers) and a
queued request holds its message.

Each check raises InvalidInput with `limit` (the constant's name), `value` and `maximum`
in its details.
"""

from __future__ import annotations

import math

from .errors import InvalidInput

MAX_CONTACTS = 8
MAX_REGIONS = 62
MAX_REGION_SETS = 200_000
# Above a Kinect v2 full-HD frame (1920 x 1080 = 2.07 M points); 2.5 M x 64 B (float64
# x y z + normals, the planner nodes' layout, padded to 64 B) fits MAX_CLOUD_BYTES.
MAX_CLOUD_POINTS = 2_500_000
MAX_CLOUD_BYTES = 160 * 2 ** 20
MARGIN_CHUNK = 4096               # region sets per margin batch (region_sets.py)

# Per-request memory (request_memory_bound): what the code below a request allocates at
# once, counted from the code that allocates it (module doc).
REQUEST_MEMORY_LIMIT = 2 * 2 ** 30
PROCESS_BASELINE_BYTES = 768 * 2 ** 20  # interpreter, torch, pinocchio, open3d, models
# 6 fields x 8 B copied, points and normals stacked as float64 (48 B), their finite rows
# (48 B) and the ObjectCloud's own arrays (48 B), temporaries of the normalisation (48 B)
DECODE_BYTES_PER_POINT = 6 * 8 + 4 * 48 + 16
# per set: its [K] int64 row (counted at MAX_CONTACTS) and the bitmasks, np.unique's
# sort and inverse, the subset decisions, margins, order and lexsort keys (generous:
# tests/perception/test_request_bounds.py traces what grows with the sets)
REGION_SET_BYTES = 1024
# ObjectCloud, KD-trees, region surfaces, potential field, IK samples on max_points
PIPELINE_BYTES_PER_POINT = 4096


def request_memory_bound(num_probes: int = 128, max_points: int = 8192,
                         baseline: int = PROCESS_BASELINE_BYTES) -> dict[str, int]:
    """Upper bound [bytes] of one request's memory, by term and "total" (module doc).
    num_probes: region_sets' random margin probes (+ 12 axis and 1 target direction);
    max_points: the pipeline's subsample size; baseline: the process before the request."""
    probes = int(num_probes) + 13
    terms = {
        "message": MAX_CLOUD_BYTES,
        "row_copy": MAX_CLOUD_BYTES,
        "decoded": MAX_CLOUD_POINTS * DECODE_BYTES_PER_POINT,
        "region_sets": MAX_REGION_SETS * (8 * MAX_CONTACTS + REGION_SET_BYTES),
        "margin_chunk": 2 * MARGIN_CHUNK * MAX_CONTACTS * probes * 8,
        "pipeline": int(max_points) * PIPELINE_BYTES_PER_POINT,
    }
    terms["request"] = sum(terms.values())
    terms["baseline"] = int(baseline)
    terms["total"] = terms["request"] + terms["baseline"]
    return terms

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
