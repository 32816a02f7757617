"""URDF text handling before pinocchio sees it: parsing, mesh-path resolution, tree edits.

Pinocchio's URDF errors are often misleading (a missing mesh surfaces as "No link X in
model"), so the text is checked here first and every problem becomes a `RobotModelError`
naming the file, link or joint at fault.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from unicontact_perception.errors import RobotModelError


def example_robot_data_share() -> Path | None:
    """`<prefix>/share` holding `example-robot-data/robots/...` (the cmeel wheel layout)."""
    import pinocchio

    here = Path(pinocchio.__file__).resolve()
    for parent in here.parents:
        cand = parent / "cmeel.prefix" / "share"
        if (cand / "example-robot-data").is_dir():
            return cand
        cand = parent / "share"
        if (cand / "example-robot-data").is_dir():
            return cand
    return None


def package_name(package_dir: Path) -> str | None:
    """The <name> a folder's package.xml declares (None without a readable one)."""
    manifest = package_dir / "package.xml"
    if not manifest.is_file():
        return None
    try:
        name = ET.parse(manifest).getroot().findtext("name")
    except (ET.ParseError, OSError):
        return None
    return name.strip() if name else None


def _crawl_packages(root: Path, depth: int):
    """Folders holding a package.xml under `root` (itself included), `depth` levels deep,
    not descending into a package (rospack's crawl)."""
    if not root.is_dir():
        return
    if (root / "package.xml").is_file():
        yield root
        return
    if depth <= 0:
        return
    try:
        children = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    except OSError:
        return
    for child in children:
        yield from _crawl_packages(child, depth - 1)


ANCESTOR_LEVELS = 6    # package.xml search from the URDF's folder up this many parents
CRAWL_DEPTH = 3        # ROS_PACKAGE_PATH entries are crawled this deep


def find_package(name: str, base_dir: Path | None) -> Path | None:
    """The folder of ROS package `name`, searched as ROS does: the ament index
    (AMENT_PREFIX_PATH/share/NAME), ROS_PACKAGE_PATH (crawled for package.xml), then up
    the tree from the description's folder (an ancestor, or a child of an ancestor, whose
    package.xml declares the name: a description inside its own package or a sibling
    package of one workspace)."""
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix and (Path(prefix) / "share" / name).is_dir():
            return Path(prefix) / "share" / name
    for entry in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep):
        for pkg in _crawl_packages(Path(entry), CRAWL_DEPTH) if entry else ():
            if package_name(pkg) == name:
                return pkg
    if base_dir is not None:
        for ancestor in [base_dir, *base_dir.parents][:ANCESTOR_LEVELS + 1]:
            if package_name(ancestor) == name:
                return ancestor
            for pkg in _crawl_packages(ancestor, 1):
                if pkg != ancestor and package_name(pkg) == name:
                    return pkg
    return None


def default_package_dirs() -> list[Path]:
    """Folders searched for `package://NAME/...`: ROS paths, then example-robot-data."""
    dirs: list[Path] = []
    for var in ("ROS_PACKAGE_PATH",):
        dirs += [Path(p) for p in os.environ.get(var, "").split(os.pathsep) if p]
    for var in ("AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        dirs += [Path(p) / "share" for p in os.environ.get(var, "").split(os.pathsep) if p]
    erd = example_robot_data_share()
    if erd is not None:
        dirs.append(erd)
    return dirs


def parse_urdf(text: str, source: str) -> ET.Element:
    """Parse URDF XML; `source` names the file (or 'robot_description') in errors."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise RobotModelError(f"malformed URDF {source}: {exc}", source=source) from exc
    if root.tag != "robot":
        raise RobotModelError(f"malformed URDF {source}: root element is <{root.tag}>, "
                              "expected <robot>", source=source)
    links = {ln.get("name") for ln in root.findall("link")}
    if not links:
        raise RobotModelError(f"malformed URDF {source}: no <link> elements", source=source)
    for joint in root.findall("joint"):
        name = joint.get("name")
        for tag in ("parent", "child"):
            el = joint.find(tag)
            if el is None or el.get("link") not in links:
                raise RobotModelError(
                    f"malformed URDF {source}: joint '{name}' has {tag} link "
                    f"'{None if el is None else el.get('link')}' that is not defined",
                    source=source, joint=name)
        if joint.get("type") not in ("fixed", "revolute", "continuous", "prismatic",
                                     "floating", "planar"):
            raise RobotModelError(f"malformed URDF {source}: joint '{name}' has unknown "
                                  f"type '{joint.get('type')}'", source=source, joint=name)
    for link in root.findall("link"):
        for coll in link.findall("collision"):
            geom = coll.find("geometry")
            if geom is None or len(geom) == 0:
                raise RobotModelError(f"malformed URDF {source}: link '{link.get('name')}' "
                                      "has a <collision> without geometry", source=source)
            kind = geom[0].tag
            if kind not in ("box", "sphere", "cylinder", "mesh"):
                raise RobotModelError(
                    f"URDF {source}: link '{link.get('name')}' uses collision geometry "
                    f"<{kind}>, supported: box, sphere, cylinder, mesh", source=source)
    return root


def resolve_mesh_path(filename: str, base_dir: Path | None,
                      package_dirs: list[Path]) -> Path | None:
    """Absolute path of a URDF mesh reference, or None if it cannot be found."""
    if filename.startswith("file://"):
        filename = filename[len("file://"):]
    if filename.startswith("package://"):
        rest = filename[len("package://"):]
        pkg, _, rel = rest.partition("/")
        found = find_package(pkg, base_dir)
        if found is not None and (found / rel).is_file():
            return (found / rel).resolve()
        for d in package_dirs:
            for cand in (d / pkg / rel, d / rest):
                if cand.is_file():
                    return cand.resolve()
        # A package that is the URDF's own ancestor folder (common for copied descriptions).
        if base_dir is not None:
            for parent in [base_dir, *base_dir.parents]:
                if parent.name == pkg and (parent / rel).is_file():
                    return (parent / rel).resolve()
        return None
    path = Path(filename)
    if not path.is_absolute():
        if base_dir is None:
            return None
        path = base_dir / path
    return path.resolve() if path.is_file() else None


def resolve_meshes(root: ET.Element, source: str, base_dir: Path | None,
                   package_dirs: list[Path], geometry_kinds: tuple[str, ...] = ("collision",)
                   ) -> None:
    """Rewrite mesh filenames (in place) to absolute paths; raise naming any missing mesh.

    Visual meshes are dropped rather than resolved: only collision geometry is used.
    """
    for link in root.findall("link"):
        for vis in link.findall("visual"):
            link.remove(vis)
        for kind in geometry_kinds:
            for el in link.findall(kind):
                mesh = el.find("geometry/mesh")
                if mesh is None:
                    continue
                ref = mesh.get("filename", "")
                found = resolve_mesh_path(ref, base_dir, package_dirs)
                if found is None:
                    raise RobotModelError(
                        f"URDF {source}: mesh file '{ref}' of link '{link.get('name')}' not "
                        f"found ({_where_searched(ref, base_dir, package_dirs)})",
                        source=source, link=link.get("name"), mesh=ref)
                mesh.set("filename", str(found))


def _where_searched(ref: str, base_dir: Path | None, package_dirs: list[Path]) -> str:
    """Where resolve_mesh_path looked for `ref`, for the error message."""
    if ref.startswith("package://"):
        pkg = ref[len("package://"):].partition("/")[0]
        found = find_package(pkg, base_dir)
        if found is not None:
            return f"package '{pkg}' is {found}, which has no such file"
        return (f"package '{pkg}' not found in AMENT_PREFIX_PATH, ROS_PACKAGE_PATH or a "
                f"package.xml up the tree from {base_dir}; also tried "
                f"{[str(d) for d in package_dirs]}")
    return f"relative to {base_dir}"


@dataclass
class UrdfTree:
    """Link/joint topology of a URDF (names only)."""

    root_link: str
    parent_joint: dict[str, str] = field(default_factory=dict)   # child link -> joint
    joint_parent: dict[str, str] = field(default_factory=dict)   # joint -> parent link
    joint_child: dict[str, str] = field(default_factory=dict)    # joint -> child link
    joint_type: dict[str, str] = field(default_factory=dict)
    children: dict[str, list[str]] = field(default_factory=dict)  # link -> child links
    has_collision: dict[str, bool] = field(default_factory=dict)
    mimic: dict[str, str] = field(default_factory=dict)           # follower -> leader joint

    def ancestors_joints(self, link: str) -> list[str]:
        out = []
        while link in self.parent_joint:
            j = self.parent_joint[link]
            out.append(j)
            link = self.joint_parent[j]
        return out

    def leaf_links(self) -> list[str]:
        return [ln for ln, ch in self.children.items() if not ch]


def urdf_tree(root: ET.Element, source: str) -> UrdfTree:
    links = [ln.get("name") for ln in root.findall("link")]
    children: dict[str, list[str]] = {ln: [] for ln in links}
    tree = UrdfTree(root_link="", children=children)
    for link in root.findall("link"):
        tree.has_collision[link.get("name")] = link.find("collision") is not None
    for joint in root.findall("joint"):
        name = joint.get("name")
        parent, child = joint.find("parent").get("link"), joint.find("child").get("link")
        if child in tree.parent_joint:
            raise RobotModelError(f"malformed URDF {source}: link '{child}' has two parent "
                                  "joints", source=source, link=child)
        tree.parent_joint[child] = name
        tree.joint_parent[name] = parent
        tree.joint_child[name] = child
        tree.joint_type[name] = joint.get("type")
        children[parent].append(child)
        mim = joint.find("mimic")
        if mim is not None:
            tree.mimic[name] = mim.get("joint")
    roots = [ln for ln in links if ln not in tree.parent_joint]
    if len(roots) != 1:
        raise RobotModelError(f"malformed URDF {source}: expected one root link, found "
                              f"{roots}", source=source)
    tree.root_link = roots[0]
    for follower, leader in tree.mimic.items():
        if leader not in tree.joint_type:
            raise RobotModelError(f"malformed URDF {source}: joint '{follower}' mimics "
                                  f"unknown joint '{leader}'", source=source)
    return tree


def _subtree_links(root: ET.Element, link: str) -> set[str]:
    """`link` and every link below it."""
    tree = urdf_tree(root, "edit")
    below, stack = set(), [link]
    while stack:
        name = stack.pop()
        below.add(name)
        stack += tree.children.get(name, [])
    return below


def remove_subtree(root: ET.Element, link: str) -> list[str]:
    """Delete `link`, everything below it and its parent joint; returns removed joints."""
    doomed_links = _subtree_links(root, link)
    removed = []
    for joint in list(root.findall("joint")):
        if joint.find("child").get("link") in doomed_links:
            removed.append(joint.get("name"))
            root.remove(joint)
    for el in list(root.findall("link")):
        if el.get("name") in doomed_links:
            root.remove(el)
    return removed


def keep_subtree(root: ET.Element, link: str) -> None:
    """Make `link` the new root: delete every link/joint not below it."""
    keep = _subtree_links(root, link)
    for joint in list(root.findall("joint")):
        child = joint.find("child").get("link")
        if child not in keep or child == link:
            root.remove(joint)
    for el in list(root.findall("link")):
        if el.get("name") not in keep:
            root.remove(el)


def to_text(root: ET.Element) -> str:
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="unicode")
