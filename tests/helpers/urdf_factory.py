"""Small URDFs built from primitives, for tests of code that takes "any URDF".

write_primitive_hand_urdf(path, num_fingers=3, ...) writes a hand never seen by the code:
a box palm, `num_fingers` fingers spread around the palm's z axis, each a chain of
`phalanges` revolute joints (axis y of the finger frame, i.e. flexion toward the palm axis)
with cylinder links, ending in a fixed fingertip link `finger{i}_tip` carrying a sphere.
"""

from __future__ import annotations

import math
from pathlib import Path

PHALANX_LENGTH = 0.04   # [m]
PHALANX_RADIUS = 0.008  # [m]
TIP_RADIUS = 0.009      # [m]
PALM_RADIUS = 0.035     # [m] finger bases sit on this circle


def primitive_hand_urdf(num_fingers: int = 3, phalanges: int = 2, mimic_distal: bool = False,
                        mimic_multiplier: float = 0.8, mimic_offset: float = 0.1,
                        mesh_filename: str | None = None, name: str = "test_hand",
                        joint_limits: tuple[float, float] = (-0.3, 1.4)) -> str:
    """URDF text. `mimic_distal`: joint k>0 of each finger mimics joint 0 of that finger
    (value = multiplier * leader + offset). `mesh_filename`: the palm uses this mesh instead
    of a box (e.g. a missing file, to test errors). joint_limits: every joint's [rad]."""
    palm_geom = (f'<mesh filename="{mesh_filename}"/>' if mesh_filename
                 else '<box size="0.09 0.09 0.02"/>')
    parts = [f'<robot name="{name}">',
             f'<link name="palm"><collision><origin xyz="0 0 -0.01" rpy="0 0 0"/>'
             f'<geometry>{palm_geom}</geometry></collision></link>']
    for i in range(num_fingers):
        yaw = 2 * math.pi * i / num_fingers
        parent = "palm"
        for k in range(phalanges):
            link = f"finger{i}_link{k}"
            parts.append(
                f'<link name="{link}"><collision><origin xyz="0 0 {PHALANX_LENGTH / 2}" '
                f'rpy="0 0 0"/><geometry><cylinder radius="{PHALANX_RADIUS}" '
                f'length="{PHALANX_LENGTH}"/></geometry></collision></link>')
            if k == 0:
                origin = (f'xyz="{PALM_RADIUS * math.cos(yaw):.6f} '
                          f'{PALM_RADIUS * math.sin(yaw):.6f} 0" rpy="0 0 {yaw:.6f}"')
            else:
                origin = f'xyz="0 0 {PHALANX_LENGTH}" rpy="0 0 0"'
            mimic = (f'<mimic joint="finger{i}_joint0" multiplier="{mimic_multiplier}" '
                     f'offset="{mimic_offset}"/>' if mimic_distal and k > 0 else "")
            # Rotation about -y of a finger frame whose x points outward tilts it inward.
            parts.append(
                f'<joint name="finger{i}_joint{k}" type="revolute"><parent link="{parent}"/>'
                f'<child link="{link}"/><origin {origin}/><axis xyz="0 -1 0"/>'
                f'<limit lower="{joint_limits[0]}" upper="{joint_limits[1]}" effort="1" '
                f'velocity="2"/>{mimic}</joint>')
            parent = link
        parts.append(f'<link name="finger{i}_tip"><collision><geometry><sphere '
                     f'radius="{TIP_RADIUS}"/></geometry></collision></link>')
        parts.append(f'<joint name="finger{i}_tip_joint" type="fixed"><parent link="{parent}"/>'
                     f'<child link="finger{i}_tip"/><origin xyz="0 0 {PHALANX_LENGTH}" '
                     'rpy="0 0 0"/></joint>')
    parts.append("</robot>")
    return "\n".join(parts)


def write_primitive_hand_urdf(path: str | Path, num_fingers: int = 3, phalanges: int = 2,
                              **kwargs) -> Path:
    """Write `primitive_hand_urdf(...)` to `path`; returns the path."""
    path = Path(path)
    path.write_text(primitive_hand_urdf(num_fingers, phalanges, **kwargs))
    return path
