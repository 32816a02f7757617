"""ROS 2 message types for bags: full ros2msg definition text, RIHS01 type hash, Python class.

The definition text is built the way rosbag2's LocalMessageDefinitionSource does for
`ros2 bag record` (Jazzy): the root type's .msg file from its package share directory,
then every dependency once (depth first, sorted), each after a line of 80 '=' and
`MSG: pkg/Type` (the name as the .msg file writes it). The RIHS01 hash comes from the type's generated
`share/<pkg>/msg/<Type>.json` (rosidl_generator_type_description), as rosbag2 stores it.
"""

from __future__ import annotations

import importlib
import json
import re
from functools import lru_cache
from pathlib import Path

DELIMITER = "=" * 80 + "\n"
PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16",
              "uint16", "int32", "uint32", "int64", "uint64", "string", "wstring"}
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")


class SchemaError(RuntimeError):
    """A type name that cannot be resolved to a .msg definition / class / hash."""


def split_type(type_name: str) -> tuple[str, str, str]:
    """'pkg/msg/Type' or 'pkg/Type' -> (pkg, 'msg', Type)."""
    parts = type_name.split("/")
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    if len(parts) == 3 and all(parts):
        return parts[0], parts[1], parts[2]
    raise SchemaError(f"not a ROS 2 type name: '{type_name}'")


def normalise(type_name: str) -> str:
    pkg, ns, name = split_type(type_name)
    return f"{pkg}/{ns}/{name}"


@lru_cache(maxsize=None)
def _share(pkg: str) -> Path:
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

    try:
        return Path(get_package_share_directory(pkg))
    except PackageNotFoundError as exc:
        raise SchemaError(f"package '{pkg}' not found in the ament index") from exc


def _msg_text(type_name: str) -> str:
    pkg, ns, name = split_type(type_name)
    path = _share(pkg) / ns / f"{name}.msg"
    if not path.is_file():
        raise SchemaError(f"no .msg definition for {type_name} ({path})")
    return path.read_text()


def dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a .msg text, as 'pkg/Type' (sorted, unique)."""
    deps = set()
    for match in _FIELD_TYPE.finditer(_strip_comments(text)):
        t = match.group(1)
        if t in PRIMITIVES:
            continue
        deps.add(t if "/" in t else f"{package}/{t}")
    return sorted(deps)


def _strip_comments(text: str) -> str:
    return "\n".join(line.split("#", 1)[0] for line in text.splitlines())


@lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    """Full ros2msg text of a type with its dependencies (module doc)."""
    seen: set[str] = set()

    def expand(name: str, depth: int) -> str:
        if depth > 50:
            raise SchemaError(f"dependency recursion too deep resolving {type_name}")
        text = _msg_text(name)
        out = text
        for dep in dependencies(text, split_type(name)[0]):
            if dep not in seen:  # named as in the .msg file: 'std_msgs/Header'
                seen.add(dep)
                out += "\n" + DELIMITER + f"MSG: {dep}\n" + expand(dep, depth + 1)
        return out

    return expand(normalise(type_name), 0)


@lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """RIHS01 hash of the type from its generated .json ('' if the json is missing)."""
    pkg, ns, name = split_type(normalise(type_name))
    base = name.split("_")[0] if ns == "srv" else name
    path = _share(pkg) / ns / f"{base}.json"
    if not path.is_file():
        return ""
    for entry in json.loads(path.read_text()).get("type_hashes", []):
        if entry.get("type_name") == f"{pkg}/{ns}/{name}":
            return entry["hash_string"]
    return ""


@lru_cache(maxsize=None)
def message_class(type_name: str) -> type:
    """The rosidl Python class of 'pkg/msg/Type'."""
    pkg, ns, name = split_type(type_name)
    try:
        return getattr(importlib.import_module(f"{pkg}.{ns}"), name)
    except (ImportError, AttributeError) as exc:
        raise SchemaError(f"no Python message class for {type_name}") from exc


def type_name_of(msg_or_cls) -> str:
    """'pkg/msg/Type' of a rosidl message instance or class."""
    cls = msg_or_cls if isinstance(msg_or_cls, type) else type(msg_or_cls)
    module = cls.__module__.split(".")  # pkg.msg._type
    return f"{module[0]}/{module[1]}/{cls.__name__}"
