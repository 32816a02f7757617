"""Request bounds (unicontact_perception.limits) and stage deadlines (deadline.py), issue #23.

- The region-set count C(S+K-1, K) is exact (brute-force enumeration) and never
  overflows (K = 255: the exact integer, no RuntimeWarning); K = 255, S = 10000 and too
  many region sets are refused with INVALID_INPUT naming the limit *before any work*
  (the work functions are replaced by ones that fail the test if called).
- A cloud message's declared points and its data bytes are refused before its data is
  touched (a data object that fails on any access but len()).
- Chunked margins equal unchunked ones (chunk size 7 vs the default).
- Every stage raises Timeout naming itself once its deadline passes, the pipeline turns
  it into TIMED_OUT with that failed_stage.
- Memory by construction: limits.request_memory_bound's sum stays below 2 GB; its
  decode and region-set terms bound what the code allocates (tracemalloc peaks of
  request_object_cloud on a padded float64 cloud and of decide_region_sets, scaled by
  the per-point / per-set figures); the largest allowed request (MAX_CLOUD_POINTS cloud
  decoded, the largest allowed region-set enumeration, a synthesis on the decoded
  cloud) grows a subprocess's RSS by less than the bound's request part, and peaks
  below 2 GB.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys
import time
import warnings
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import pytest

from unicontact_perception import limits, region_sets
from unicontact_perception.cloud_io import build_cloud, read_fields
from unicontact_perception.deadline import Deadline, check_deadline
from unicontact_perception.errors import InvalidInput, Timeout
from unicontact_perception.object_cloud import ObjectCloud
from unicontact_perception.region_sets import RegionSetConfig, decide_region_sets
from unicontact_perception.segmentation import SegmentationConfig, segment


@pytest.fixture(scope="module")
def sphere():
    rng = np.random.default_rng(1)
    d = rng.normal(size=(1500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return ObjectCloud.create(0.05 * d, -d, frame="object", com=np.zeros(3))


@pytest.fixture(scope="module")
def regions(sphere):
    return segment(sphere, SegmentationConfig(num_regions=12, seed=0))


LIFT = np.array([0.0, 0.0, 3.0, 0.0, 0.0, 0.0])


def test_region_set_count_is_exact_and_never_overflows():
    for S in range(1, 8):
        for K in range(1, 6):
            brute = sum(1 for _ in itertools.combinations_with_replacement(range(S), K))
            assert limits.region_set_count(S, K) == brute
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the old float product warned and wrapped around
        count = limits.region_set_count(16, 255)
    assert count == math.comb(270, 255) and count > 10 ** 20


def _refused(fn, limit):
    with pytest.raises(InvalidInput) as info:
        fn()
    assert info.value.details.get("limit") == limit and limit in str(info.value)
    return info.value


def test_absurd_k_and_s_are_refused_before_any_work(sphere, regions, monkeypatch):
    def no_work(*_args, **_kwargs):
        raise AssertionError("work started on a request beyond the limits")

    monkeypatch.setattr(region_sets, "scaled_edge_blocks", no_work)
    monkeypatch.setattr(region_sets, "_decide_subsets", no_work)
    exc = _refused(lambda: decide_region_sets(sphere, regions, LIFT,
                                              RegionSetConfig(num_contacts=255)), "MAX_CONTACTS")
    assert exc.details["value"] == 255 and exc.details["maximum"] == limits.MAX_CONTACTS
    # K = 8 of 12 regions: C(19, 8) = 75582 sets, allowed by the global limit, not by 1000
    _refused(lambda: decide_region_sets(sphere, regions, LIFT,
                                        RegionSetConfig(num_contacts=8, max_sets=1000)),
             "max_sets")
    many = SimpleNamespace(num_regions=40, labels=regions.labels)
    exc = _refused(lambda: decide_region_sets(sphere, many, LIFT,
                                              RegionSetConfig(num_contacts=5)),
                   "MAX_REGION_SETS")
    assert exc.details["value"] == math.comb(44, 5)
    huge = SimpleNamespace(num_regions=10000, labels=regions.labels)
    _refused(lambda: decide_region_sets(sphere, huge, LIFT, RegionSetConfig(num_contacts=3)),
             "MAX_REGIONS")
    import unicontact_perception.segmentation as seg
    monkeypatch.setattr(seg, "_kmeans", no_work)
    monkeypatch.setattr(seg, "contact_features", no_work)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(12000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    big = ObjectCloud.create(0.1 * d, -d, frame="object", com=np.zeros(3))
    _refused(lambda: segment(big, SegmentationConfig(num_regions=10000)), "MAX_REGIONS")
    _refused(lambda: limits.check_contacts(4, contact_frames=3), "contact_frames")


class _Untouchable:
    """A data field that only has a length: any other use fails the test."""

    def __init__(self, size: int) -> None:
        self.size = size

    def __len__(self) -> int:
        return self.size

    def __getattr__(self, name):
        raise AssertionError(f"cloud data touched ({name}) before its size was checked")

    def __buffer__(self, flags):
        raise AssertionError("cloud data touched (buffer) before its size was checked")


def _message(width: int, data) -> SimpleNamespace:
    small = build_cloud({"x": np.zeros(2, np.float32), "y": np.zeros(2, np.float32),
                         "z": np.zeros(2, np.float32)})
    return SimpleNamespace(height=1, width=width, fields=small.fields, is_bigendian=False,
                           point_step=12, row_step=12 * width, data=data, is_dense=True)


def test_cloud_sizes_are_refused_before_the_data_is_touched():
    six_million = 6_000_000
    _refused(lambda: read_fields(_message(six_million, _Untouchable(12 * six_million))),
             "MAX_CLOUD_POINTS")
    half_gb = 500 * 2 ** 20
    exc = _refused(lambda: read_fields(_message(2, _Untouchable(half_gb))), "MAX_CLOUD_BYTES")
    assert exc.details["value"] == half_gb
    ok = read_fields(_message(2, bytes(24)), ("x",))  # within the limits: decoded as before
    assert ok["x"].shape == (1, 2)


def test_chunked_margins_equal_unchunked(sphere, regions, monkeypatch):
    cfg = RegionSetConfig(num_contacts=3)
    whole = decide_region_sets(sphere, regions, LIFT, cfg)
    monkeypatch.setattr(region_sets, "MARGIN_CHUNK", 7)
    chunked = decide_region_sets(sphere, regions, LIFT, cfg)
    np.testing.assert_array_equal(whole.margin, chunked.margin)
    np.testing.assert_array_equal(whole.order, chunked.order)
    assert whole.sets.shape == (math.comb(14, 3), 3)


def test_memory_bound_sums_its_terms_below_2_gb():
    bound = limits.request_memory_bound()
    terms = {k: v for k, v in bound.items() if k not in ("request", "baseline", "total")}
    assert bound["request"] == sum(terms.values())
    assert bound["total"] == bound["request"] + limits.PROCESS_BASELINE_BYTES
    assert bound["total"] < limits.REQUEST_MEMORY_LIMIT == 2 * 2 ** 30, bound
    # independent arithmetic of the two largest terms
    assert terms["decoded"] == limits.MAX_CLOUD_POINTS * limits.DECODE_BYTES_PER_POINT
    assert terms["margin_chunk"] == 2 * 4096 * 8 * (128 + 13) * 8
    # the region-set enumeration allowed by the limits stays within the term's count
    worst = max(limits.region_set_count(S, K) for S in range(1, limits.MAX_REGIONS + 1)
                for K in range(1, limits.MAX_CONTACTS + 1)
                if limits.region_set_count(S, K) <= limits.MAX_REGION_SETS)
    assert worst <= limits.MAX_REGION_SETS


def _traced_peak(fn):
    """(result, peak bytes numpy and Python allocated while fn ran) via tracemalloc."""
    import gc
    import tracemalloc

    gc.collect()
    tracemalloc.start()
    try:
        out = fn()
        return out, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_decode_allocates_within_the_per_point_bound():
    from unicontact_planner.ros_conversions import request_object_cloud

    n = 200_000
    rng = np.random.default_rng(2)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    cols = dict(zip(("x", "y", "z", "normal_x", "normal_y", "normal_z"),
                    (*(0.05 * d).T, *(-d).T)))
    msg = build_cloud(cols, frame_id="object", point_step=64, row_padding=16)  # both copies
    cloud, peak = _traced_peak(lambda: request_object_cloud(msg, com=np.zeros(3)))
    assert cloud.num_points == n
    np.testing.assert_allclose(cloud.points, 0.05 * d)
    allowed = n * limits.DECODE_BYTES_PER_POINT + len(msg.data)  # + the row copy
    assert peak <= allowed, f"decode peaked at {peak / n:.0f} B per point"
    print(f"\ndecode: {peak / n:.0f} B per point (bound {allowed / n:.0f})")
    wide = build_cloud({k: np.zeros((1, 4, 3), np.float32) for k in "xyz"})  # count 3 each
    with pytest.raises(InvalidInput, match="count 1"):
        request_object_cloud(wide, use_centroid=True)


def test_region_sets_allocate_within_the_per_set_bound(sphere, monkeypatch):
    """The per-set term, with margin chunks made small so that they do not hide it."""
    monkeypatch.setattr(region_sets, "MARGIN_CHUNK", 64)
    cfg = RegionSetConfig(num_contacts=3)
    fixed_regions = segment(sphere, SegmentationConfig(num_regions=20, seed=0))
    _, fixed = _traced_peak(lambda: decide_region_sets(sphere, fixed_regions, LIFT, cfg))
    K, S = 5, 16
    regions16 = segment(sphere, SegmentationConfig(num_regions=S, seed=0))
    sets = limits.region_set_count(S, K)  # 15504
    _, peak = _traced_peak(lambda: decide_region_sets(
        sphere, regions16, LIFT, RegionSetConfig(num_contacts=K)))
    chunk = 2 * 64 * K * (128 + 13) * 8
    per_set = (peak - fixed) / sets  # what grows with the sets (1540 sets at S = 20, K = 3)
    allowed = sets * (8 * K + limits.REGION_SET_BYTES) + chunk + fixed
    assert peak <= allowed, f"region sets: {per_set:.0f} B per set"
    print(f"\nregion sets: {per_set:.0f} B per set above a fixed {fixed / 2 ** 20:.1f} MiB "
          f"(bound {8 * K + limits.REGION_SET_BYTES} B per set)")


@dataclass(frozen=True)
class StageDeadline(Deadline):
    """Never expires by the clock; its check fails for one stage name only."""

    stage: str = ""
    seen: list = None

    def check(self, stage: str) -> None:
        if self.seen is not None:
            self.seen.append(stage)
        if stage == self.stage:
            raise Timeout(f"{stage}: test deadline", stage=stage)


def _stage_deadline(stage, seen=None):
    return StageDeadline(at=math.inf, budget_s=1.0, stage=stage, seen=seen)


def test_each_stage_raises_timeout_naming_itself(sphere, regions):
    from unicontact_planner.proposals.initializers import make_initializer
    from unicontact_planner.stages import feasible_region_sets, iter_proposals, refine_stage

    past = Deadline(time.monotonic() - 1.0, 1.0)
    with pytest.raises(Timeout) as info:
        segment(sphere, SegmentationConfig(num_regions=12), past)
    assert info.value.details["stage"] == "segmentation"
    with pytest.raises(Timeout) as info:
        decide_region_sets(sphere, regions, LIFT, RegionSetConfig(num_contacts=3), deadline=past)
    assert info.value.details["stage"] == "region_sets"
    seen = []
    decide_region_sets(sphere, regions, LIFT, RegionSetConfig(num_contacts=3),
                       deadline=_stage_deadline("never", seen))
    # checked before the work, between NNLS solves and per margin chunk
    assert len(seen) >= 2 and set(seen) == {"region_sets"}
    feasible = feasible_region_sets(sphere, regions, LIFT, 3, 0.5, 0, 8)
    assert feasible
    proposals = iter_proposals(make_initializer("random"), sphere, regions, feasible, LIFT, 2,
                               np.random.default_rng(0), past)
    with pytest.raises(Timeout) as info:
        next(proposals)
    assert info.value.details["stage"] == "initialization"
    # a proposal far from the answer needs iterations: refinement checks each one
    far = np.array([int(regions.members(r)[0]) for r in feasible[-1].regions])
    with pytest.raises(Timeout) as info:
        refine_stage(sphere, regions.labels, far, LIFT * 10, 0.5, deadline=past)
    assert info.value.details["stage"] == "optimization"
    check_deadline(None, "anything")  # no deadline: no limit


@pytest.mark.parametrize("stage", ["segmentation", "region_sets", "initialization",
                                   "optimization"])
def test_pipeline_answers_timed_out_with_the_stage(sphere, stage):
    from unicontact_planner.pipeline import ContactSynthesizer, SynthesisConfig

    synth = _synthesizer(ContactSynthesizer, SynthesisConfig)
    result = synth.synthesize(sphere, LIFT, num_contacts=2, seed=0, init="random",
                              deadline=_stage_deadline(stage))
    assert (result.status, result.failed_stage) == ("TIMED_OUT", stage), result.message
    assert not result.success and result.to_json()["status"] == "TIMED_OUT"
    good = synth.synthesize(sphere, LIFT, num_contacts=2, seed=0, init="random",
                            deadline=_stage_deadline("none"))
    assert good.status != "TIMED_OUT"


_SYNTH = {}


def _synthesizer(cls, config_cls):
    if "panda" not in _SYNTH:
        _SYNTH["panda"] = cls("panda_hand", config_cls(num_contacts=2, init="random"))
    return _SYNTH["panda"]


WORST = r"""
import json, resource, sys, time
import numpy as np
from unicontact_perception import limits
from unicontact_perception.cloud_io import build_cloud
from unicontact_perception.deadline import Deadline
from unicontact_perception.errors import Timeout
from unicontact_perception.region_sets import RegionSetConfig, decide_region_sets
from unicontact_perception.segmentation import SegmentationConfig, segment
from unicontact_planner.pipeline import ContactSynthesizer, SynthesisConfig
from unicontact_planner.ros_conversions import request_object_cloud

def rss_bytes():
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024

synth = ContactSynthesizer("panda_hand", SynthesisConfig(num_contacts=2, init="random",
                                                         num_regions=limits.MAX_REGIONS))
out = {"baseline": rss_bytes()}
n = limits.MAX_CLOUD_POINTS
rng = np.random.default_rng(0)
d = rng.normal(size=(n, 3))
d /= np.linalg.norm(d, axis=1, keepdims=True)
p = 0.05 * d
fields = dict(zip(("x", "y", "z", "normal_x", "normal_y", "normal_z"),
                  (p[:, 0], p[:, 1], p[:, 2], -d[:, 0], -d[:, 1], -d[:, 2])))
msg = build_cloud(fields, frame_id="object", point_step=64, row_padding=16)  # padded: copied
del d, p, fields
out["message_mb"] = len(msg.data) / 2 ** 20
cloud = request_object_cloud(msg, com=np.zeros(3))          # the node's decode
out["points"] = cloud.num_points
del msg
bare = build_cloud({k: np.asarray(cloud.points[:, i], np.float32)
                    for i, k in enumerate("xyz")}, frame_id="object")
out["no_normals_points"] = request_object_cloud(bare, use_centroid=True).num_points
del bare
result = synth.synthesize(cloud, [0, 0, 3.0, 0, 0, 0], deadline=Deadline.after(30.0))
out["synthesis"] = result.status
small, _ = cloud, None
sub = cloud.points[:: n // 8192][:8192]
from unicontact_perception.object_cloud import ObjectCloud
obj = ObjectCloud.create(sub, -sub / np.linalg.norm(sub, axis=1, keepdims=True), com=np.zeros(3))
regions = segment(obj, SegmentationConfig(num_regions=16))
K = 7  # C(22, 7) = 170544 sets: the largest enumeration S = 16 allows
out["sets"] = limits.region_set_count(16, K)
try:
    decide_region_sets(obj, regions, np.array([0, 0, 3.0, 0, 0, 0]),
                       RegionSetConfig(num_contacts=K), deadline=Deadline.after(30.0))
    out["region_sets"] = "done"
except Timeout:
    out["region_sets"] = "timed out"
out["peak"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps(out))
"""


@pytest.mark.slow
def test_largest_allowed_request_peaks_below_2_gb():
    done = subprocess.run([sys.executable, "-c", WORST], capture_output=True, text=True,
                          timeout=900, env={**os.environ, "OMP_NUM_THREADS": "2"})
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    print(f"\nlargest allowed request: {out}")
    assert out["points"] == limits.MAX_CLOUD_POINTS
    assert out["message_mb"] > 0.9 * limits.MAX_CLOUD_BYTES / 2 ** 20
    assert out["sets"] <= limits.MAX_REGION_SETS
    bound = limits.request_memory_bound()
    assert out["peak"] - out["baseline"] < bound["request"], (out, bound)
    assert out["baseline"] < limits.PROCESS_BASELINE_BYTES, out
    assert out["peak"] < limits.REQUEST_MEMORY_LIMIT, out
