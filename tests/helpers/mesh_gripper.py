"""A parallel gripper whose collision geometry is STL meshes, written into a folder.

    write_mesh_gripper(folder) -> Path of the URDF (a ROS package: folder/package.xml)

Built from trimesh boxes and cylinders, the vertices already in each link's frame (the
URDF <collision> origins are identity, as in CAD exports):
- palm: a U-shaped bracket (base plate + two side walls: one closed, non-convex mesh)
  from z = -0.04 to 0.01;
- left_finger / right_finger: boxes on prismatic joints along +y / -y from y = +-0.02
  (range [FINGER_MIN, FINGER_MAX] [m]; both far negative, the fingers run into each
  other; far positive, into the palm's walls);
- left_tip / right_tip: cylinders (axis z, centred on each finger's end, 1 mm proud of its
  inner face) fixed to the fingers: the contact links.
`gripper_parts()` gives every link's exact convex pieces (trimesh meshes, link frame) for
independent checks.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

FINGER_MIN, FINGER_MAX = -0.03, 0.045   # [m] finger joint range
FINGER_OFFSET = 0.02                    # [m] finger joint origins at y = +-this
FINGER_SIZE = (0.02, 0.012, 0.06)       # [m] finger box (x, y, z), base at z = 0
TIP_RADIUS, TIP_LENGTH = 0.007, 0.02    # [m] fingertip cylinder along z (a pin)


def _box(size, centre):
    import trimesh

    return trimesh.creation.box(extents=size,
                                transform=trimesh.transformations.translation_matrix(centre))


# The palm's U profile in its (y, z) plane, extruded along x: 10 corners and a
# triangulation (bottom strip fan, one quad per wall).
U_PROFILE = np.array([(-0.08, -0.04), (0.08, -0.04), (0.08, -0.02), (0.08, 0.01),
                      (0.068, 0.01), (0.068, -0.02), (-0.068, -0.02), (-0.068, 0.01),
                      (-0.08, 0.01), (-0.08, -0.02)])
U_TRIANGLES = np.array([(0, 1, 2), (0, 2, 5), (0, 5, 6), (0, 6, 9), (5, 2, 3), (5, 3, 4),
                        (9, 6, 7), (9, 7, 8)])
PALM_DEPTH = 0.04   # [m] along x


def palm_mesh():
    """The U-shaped palm as one closed, non-convex triangle mesh (link frame)."""
    import trimesh

    prism = trimesh.creation.extrude_triangulation(U_PROFILE, U_TRIANGLES, PALM_DEPTH)
    # (a, b, c) of the extrusion -> (x, y, z) = (c - depth / 2, a, b): a proper rotation
    v = np.asarray(prism.vertices)
    return trimesh.Trimesh(np.stack([v[:, 2] - PALM_DEPTH / 2, v[:, 0], v[:, 1]], axis=1),
                           prism.faces)


def gripper_parts() -> dict[str, list]:
    """{link: [trimesh convex pieces in the link frame]}: the exact geometry (the palm as
    the three boxes that tile its U)."""
    import trimesh

    wall_y = 0.074
    palm = [_box((PALM_DEPTH, 0.16, 0.02), (0, 0, -0.03)),
            _box((PALM_DEPTH, 0.012, 0.03), (0, wall_y, -0.005)),
            _box((PALM_DEPTH, 0.012, 0.03), (0, -wall_y, -0.005))]
    finger = [_box(FINGER_SIZE, (0, 0, FINGER_SIZE[2] / 2))]
    tip = [trimesh.creation.cylinder(radius=TIP_RADIUS, height=TIP_LENGTH, sections=48)]
    return {"palm": palm, "left_finger": finger, "right_finger": finger,
            "left_tip": tip, "right_tip": tip}


def write_mesh_gripper(folder: Path, package: str = "mesh_gripper",
                       mesh_ref: str = "package") -> Path:
    """Write meshes/*.stl, package.xml and urdf/mesh_gripper.urdf under `folder`.
    `mesh_ref`: "package" (package://PKG/meshes/...) or "relative" (../meshes/...)."""
    import trimesh

    folder = Path(folder)
    (folder / "meshes").mkdir(parents=True, exist_ok=True)
    (folder / "urdf").mkdir(exist_ok=True)
    (folder / "package.xml").write_text(
        f'<?xml version="1.0"?>\n<package format="3"><name>{package}</name>'
        '<version>0.0.0</version><description>test</description>'
        '<maintainer email="t@t">t</maintainer><license>MIT</license></package>\n')
    parts = gripper_parts()
    files = {"palm": "palm.stl", "left_finger": "finger.stl", "right_finger": "finger.stl",
             "left_tip": "tip.stl", "right_tip": "tip.stl"}
    for link, name in files.items():
        mesh = palm_mesh() if link == "palm" else trimesh.util.concatenate(parts[link])
        mesh.export(folder / "meshes" / name)

    def ref(name: str) -> str:
        return (f"package://{package}/meshes/{name}" if mesh_ref == "package"
                else f"../meshes/{name}")

    def link(name: str) -> str:
        return (f'<link name="{name}"><collision><geometry><mesh filename="{ref(files[name])}"/>'
                f'</geometry></collision></link>')

    def prismatic(name, child, sign):
        return (f'<joint name="{name}" type="prismatic"><parent link="palm"/>'
                f'<child link="{child}"/><origin xyz="0 {sign * FINGER_OFFSET} 0" rpy="0 0 0"/>'
                f'<axis xyz="0 {sign} 0"/><limit lower="{FINGER_MIN}" upper="{FINGER_MAX}" '
                f'effort="20" velocity="0.2"/></joint>')

    def fixed(name, parent, child):
        return (f'<joint name="{name}" type="fixed"><parent link="{parent}"/>'
                f'<child link="{child}"/><origin xyz="0 0 {FINGER_SIZE[2]}" rpy="0 0 0"/>'
                '</joint>')

    urdf = "\n".join(['<?xml version="1.0"?>', '<robot name="mesh_gripper">',
                      *(link(n) for n in files),
                      prismatic("left_joint", "left_finger", 1),
                      prismatic("right_joint", "right_finger", -1),
                      fixed("left_tip_joint", "left_finger", "left_tip"),
                      fixed("right_tip_joint", "right_finger", "right_tip"), "</robot>"])
    path = folder / "urdf" / "mesh_gripper.urdf"
    path.write_text(urdf + "\n")
    return path
