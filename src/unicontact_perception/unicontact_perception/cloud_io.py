"""PointCloud2 <-> numpy without ROS, and the ObjectCloud every later stage consumes.

The message side is duck-typed: anything with the sensor_msgs/PointCloud2 attributes
(height, width, fields[.name .offset .datatype .count], is_bigendian, point_step, row_step,
data, is_dense, optionally header.frame_id) works, so the ROS adapter passes the real
message straight in; `CloudMessage` / `PointField` are the plain equivalents used by
tests and by `build_cloud`. Decoding follows sensor_msgs_py: one numpy structured dtype
with explicit offsets and itemsize = point_step (so padding and any field order are
handled), byte order from is_bigendian, rows sliced to width * point_step when row_step
adds row padding. Everything is validated at this boundary and raises InvalidInput,
the sizes first (limits.py: MAX_CLOUD_POINTS declared points, MAX_CLOUD_BYTES of data),
before anything is copied.

Object clouds, normals and file readers live in `object_cloud.py` and are re-exported here.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import InvalidInput
from .limits import MAX_CLOUD_BYTES, MAX_CLOUD_POINTS, check_cloud_size

# sensor_msgs/PointField datatype constants.
INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)
DATATYPES: dict[int, np.dtype] = {
    INT8: np.dtype("i1"), UINT8: np.dtype("u1"), INT16: np.dtype("i2"), UINT16: np.dtype("u2"),
    INT32: np.dtype("i4"), UINT32: np.dtype("u4"), FLOAT32: np.dtype("f4"), FLOAT64: np.dtype("f8"),
}
_DATATYPE_OF = {v.str[1:]: k for k, v in DATATYPES.items()}


@dataclass(frozen=True)
class PointField:
    """One field of a cloud point: name, byte offset in the point, datatype id, count."""

    name: str
    offset: int
    datatype: int
    count: int = 1


@dataclass(frozen=True)
class CloudMessage:
    """Plain stand-in for sensor_msgs/PointCloud2 (same attribute names; header -> frame_id)."""

    height: int
    width: int
    fields: tuple[PointField, ...]
    is_bigendian: bool
    point_step: int
    row_step: int
    data: bytes
    is_dense: bool
    frame_id: str = ""
    stamp: float = 0.0  # [s]; the ROS adapter maps header.stamp


def cloud_frame_id(msg: Any) -> str:
    """frame_id of a real PointCloud2 (header.frame_id) or of a CloudMessage."""
    header = getattr(msg, "header", None)
    if header is not None and hasattr(header, "frame_id"):
        return str(header.frame_id)
    return str(getattr(msg, "frame_id", ""))


def _as_int(msg: Any, name: str) -> int:
    try:
        value = int(getattr(msg, name))
    except (AttributeError, TypeError, ValueError) as exc:
        raise InvalidInput(f"cloud message has no integer '{name}'", field=name) from exc
    if value < 0:
        raise InvalidInput(f"cloud '{name}' must be >= 0, got {value}", **{name: value})
    return value


def cloud_dtype(fields: Sequence[Any], point_step: int, is_bigendian: bool) -> np.dtype:
    """Structured dtype for one point (explicit offsets, itemsize = point_step)."""
    order = ">" if is_bigendian else "<"
    names, formats, offsets = [], [], []
    for f in fields:
        name, offset = str(f.name), int(f.offset)
        datatype, count = int(f.datatype), int(getattr(f, "count", 1))
        if datatype not in DATATYPES:
            raise InvalidInput(f"field '{name}' has unknown datatype {datatype}", field=name,
                               datatype=datatype)
        if count < 1:
            raise InvalidInput(f"field '{name}' has count {count} < 1", field=name, count=count)
        base = DATATYPES[datatype].newbyteorder(order)
        if offset < 0 or offset + base.itemsize * count > point_step:
            raise InvalidInput(f"field '{name}' (offset {offset}, {base.itemsize * count} bytes) "
                               f"does not fit in point_step {point_step}", field=name,
                               offset=offset, point_step=point_step)
        if name in names:
            raise InvalidInput(f"duplicate field '{name}'", field=name)
        names.append(name)
        formats.append(base if count == 1 else (base, (count,)))
        offsets.append(offset)
    if not names:
        raise InvalidInput("cloud message has no fields")
    return np.dtype({"names": names, "formats": formats, "offsets": offsets,
                     "itemsize": point_step})


def read_fields(msg: Any, names: Sequence[str] | None = None, *,
                max_points: int = MAX_CLOUD_POINTS,
                max_bytes: int = MAX_CLOUD_BYTES) -> dict[str, np.ndarray]:
    """Decode fields as native-endian arrays of shape [height, width] (+ [count] if > 1).

    An unorganised cloud has height 1. Raises InvalidInput on inconsistent sizes, missing
    fields, data shorter than height * row_step, more than max_points declared points or
    more than max_bytes of data (limits.check_cloud_size, checked before any copy).
    """
    height, width = _as_int(msg, "height"), _as_int(msg, "width")
    point_step, row_step = _as_int(msg, "point_step"), _as_int(msg, "row_step")
    try:
        data_bytes = len(msg.data)
    except (AttributeError, TypeError) as exc:
        raise InvalidInput("cloud message has no sized 'data'", field="data") from exc
    check_cloud_size(height, width, data_bytes, max_points, max_bytes)
    dtype = cloud_dtype(list(msg.fields), point_step, bool(msg.is_bigendian))
    wanted = list(dtype.names) if names is None else list(names)
    missing = [n for n in wanted if n not in dtype.names]
    if missing:
        raise InvalidInput(f"cloud lacks fields {missing} (has {list(dtype.names)})",
                           missing=missing, fields=list(dtype.names))
    if row_step < width * point_step:
        raise InvalidInput(f"row_step {row_step} < width {width} * point_step {point_step}",
                           row_step=row_step, width=width, point_step=point_step)
    try:
        raw = np.frombuffer(msg.data, dtype=np.uint8)
    except TypeError:  # lists or other sequences of byte values
        raw = np.asarray(msg.data, dtype=np.uint8)
    if raw.size < height * row_step:
        raise InvalidInput(f"cloud data has {raw.size} bytes, expected height * row_step = "
                           f"{height * row_step}", size=int(raw.size), expected=height * row_step)
    if height * width == 0:
        points = np.zeros((height, width), dtype=dtype)
    else:
        rows = raw[:height * row_step].reshape(height, row_step)[:, :width * point_step]
        points = np.ascontiguousarray(rows).view(dtype).reshape(height, width)
    out = {}
    for n in wanted:
        arr = points[n]
        out[n] = arr.astype(arr.dtype.newbyteorder("="), copy=True)
    return out


def cloud_to_xyz(msg: Any, organised: bool = True, remove_nans: bool = False) -> np.ndarray:
    """Cloud positions [m] as float64: [height, width, 3] if organised, else [N, 3].

    remove_nans drops non-finite points (implies unorganised output).
    """
    f = read_fields(msg, ("x", "y", "z"))
    xyz = np.stack([f["x"], f["y"], f["z"]], axis=-1).astype(np.float64)
    if remove_nans:
        flat = xyz.reshape(-1, 3)
        return flat[np.all(np.isfinite(flat), axis=1)]
    return xyz if organised else xyz.reshape(-1, 3)


def build_cloud(arrays: Mapping[str, np.ndarray], *, frame_id: str = "",
                is_bigendian: bool = False, point_step: int | None = None,
                offsets: Mapping[str, int] | None = None, row_padding: int = 0,
                stamp: float = 0.0) -> CloudMessage:
    """Pack named arrays into a CloudMessage (field order = mapping order).

    Each array is [H, W] (organised) or [N] (unorganised, height 1), with an optional
    trailing [count] dimension; all share the leading shape. Datatypes follow the arrays'
    dtypes (cast float arrays to float32 first for a Kinect-style cloud). Fields are packed
    in order unless `offsets` are given; `point_step` larger than needed pads each point,
    `row_padding` bytes pad each row. is_dense is True iff x, y, z (if present) are finite.
    """
    if not arrays:
        raise InvalidInput("build_cloud needs at least one field")
    items = [(str(k), np.asarray(v)) for k, v in arrays.items()]
    lead = items[0][1].shape[:2] if items[0][1].ndim >= 2 else items[0][1].shape[:1]
    organised = len(lead) == 2 and items[0][1].ndim >= 2
    fields, cursor = [], 0
    for name, arr in items:
        key = arr.dtype.str[1:]
        if key not in _DATATYPE_OF:
            raise InvalidInput(f"field '{name}' has unsupported dtype {arr.dtype}", field=name)
        nlead = 2 if organised else 1
        if arr.shape[:nlead] != lead or arr.ndim > nlead + 1:
            raise InvalidInput(f"field '{name}' has shape {arr.shape}, expected {lead}[+count]",
                               field=name, shape=arr.shape)
        count = int(arr.shape[nlead]) if arr.ndim == nlead + 1 else 1
        offset = int(offsets[name]) if offsets and name in offsets else cursor
        fields.append(PointField(name, offset, _DATATYPE_OF[key], count))
        cursor = max(cursor, offset + arr.dtype.itemsize * count)
    step = cursor if point_step is None else int(point_step)
    dtype = cloud_dtype(fields, step, is_bigendian)  # validates offsets against point_step
    height, width = (lead if organised else (1, lead[0]))
    points = np.zeros((height, width), dtype=dtype)
    for name, arr in items:
        points[name] = arr.reshape(points[name].shape)
    row_step = width * step + int(row_padding)
    rows = np.zeros((height, row_step), dtype=np.uint8)
    if height * width:
        rows[:, :width * step] = points.view(np.uint8).reshape(height, width * step)
    names = dict(items)
    xyz = [names[k] for k in ("x", "y", "z") if k in names]
    dense = all(bool(np.all(np.isfinite(a))) for a in xyz)
    return CloudMessage(height=height, width=width, fields=tuple(fields),
                        is_bigendian=bool(is_bigendian), point_step=step, row_step=row_step,
                        data=rows.tobytes(), is_dense=dense, frame_id=frame_id, stamp=stamp)


def xyz_to_cloud(points: np.ndarray, frame_id: str = "", **kwargs: Any) -> CloudMessage:
    """float32 x, y, z cloud from [H, W, 3] (organised) or [N, 3] positions [m]."""
    p = np.asarray(points, dtype=np.float32)
    if p.ndim not in (2, 3) or p.shape[-1] != 3:
        raise InvalidInput(f"points must be [N, 3] or [H, W, 3], got {p.shape}", shape=p.shape)
    return build_cloud({"x": p[..., 0], "y": p[..., 1], "z": p[..., 2]},
                       frame_id=frame_id, **kwargs)


from .object_cloud import (  # noqa: E402  (re-export: one import site for callers)
    ObjectCloud,
    estimate_inward_normals,
    load_object_cloud,
)

__all__ = [
    "PointField", "CloudMessage", "cloud_frame_id", "cloud_dtype", "read_fields",
    "cloud_to_xyz", "build_cloud", "xyz_to_cloud", "ObjectCloud", "estimate_inward_normals",
    "load_object_cloud", "DATATYPES",
]
