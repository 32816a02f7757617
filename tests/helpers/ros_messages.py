"""Fill any rosidl message with deterministic, distinct values (every field, recursively).

Two processes that call `filled(MsgType, seed)` build equal messages, so a receiver can
check that every field of what arrived survived serialization.
"""

from __future__ import annotations

import array

from rosidl_parser.definition import (AbstractNestedType, AbstractString, Array, BasicType,
                                      BoundedSequence, NamespacedType)

_INT_RANGES = {
    "int8": (-128, 127), "uint8": (0, 255), "int16": (-32768, 32767), "uint16": (0, 65535),
    "int32": (-2**31, 2**31 - 1), "uint32": (0, 2**32 - 1),
    "int64": (-2**63, 2**63 - 1), "uint64": (0, 2**64 - 1),
    "char": (0, 255), "octet": (0, 255), "byte": (0, 255),
}


class _Counter:
    def __init__(self, seed: int) -> None:
        self.value = seed * 1000 + 1

    def next(self) -> int:
        self.value += 1
        return self.value


def _basic(type_name: str, counter: _Counter):
    n = counter.next()
    if type_name == "boolean":
        return n % 2 == 0
    if type_name in ("float", "double", "long double"):
        return n + 0.25
    if type_name in ("octet", "byte"):
        return bytes([n % 256])
    lo, hi = _INT_RANGES[type_name]
    return lo + n % (hi - lo) if lo < 0 else n % (hi + 1)


def _value(slot_type, counter: _Counter, msg_module_lookup):
    if isinstance(slot_type, BasicType):
        return _basic(slot_type.typename, counter)
    if isinstance(slot_type, AbstractString):
        return f"s{counter.next()}"
    if isinstance(slot_type, NamespacedType):
        cls = msg_module_lookup(slot_type)
        return fill(cls(), counter, msg_module_lookup)
    if isinstance(slot_type, AbstractNestedType):
        size = slot_type.size if isinstance(slot_type, Array) else 3
        if isinstance(slot_type, BoundedSequence):
            size = min(size, slot_type.maximum_size)
        return [_value(slot_type.value_type, counter, msg_module_lookup) for _ in range(size)]
    raise TypeError(f"unsupported slot type {slot_type}")


def _lookup(namespaced: NamespacedType):
    import importlib
    module = importlib.import_module(".".join(namespaced.namespaces))
    return getattr(module, namespaced.name)


def fill(msg, counter: _Counter, msg_module_lookup=_lookup):
    for (name, slot_type) in zip(msg.__slots__, msg.SLOT_TYPES):
        field = name.lstrip("_")
        value = _value(slot_type, counter, msg_module_lookup)
        current = getattr(msg, field)
        if isinstance(current, array.array):
            value = array.array(current.typecode, value)
        elif hasattr(current, "dtype"):  # numpy-backed fixed arrays
            import numpy as np
            value = np.array(value, dtype=current.dtype)
        elif isinstance(slot_type, AbstractNestedType) and isinstance(current, bytes):
            value = b"".join(value)
        setattr(msg, field, value)
    return msg


def filled(msg_type, seed: int = 0):
    """A new `msg_type` instance with every field set, reproducibly from `seed`."""
    return fill(msg_type(), _Counter(seed))


def count_leaf_fields(msg) -> int:
    """How many basic/string values a filled message holds (to show the fill is complete)."""
    total = 0
    for (name, slot_type) in zip(msg.__slots__, msg.SLOT_TYPES):
        value = getattr(msg, name.lstrip("_"))
        if isinstance(slot_type, NamespacedType):
            total += count_leaf_fields(value)
        elif isinstance(slot_type, AbstractNestedType) and isinstance(slot_type.value_type, NamespacedType):
            total += sum(count_leaf_fields(v) for v in value)
        elif isinstance(slot_type, AbstractNestedType):
            total += len(value)
        else:
            total += 1
    return total
