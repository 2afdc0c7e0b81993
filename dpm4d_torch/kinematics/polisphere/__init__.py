"""Polisphere body model: spheres along the limbs, a torso grid, a head (paper §2.4, Figs. 3-4).

The paper models each body part "using two points, between these two points we have one
number defined of spheres, the first and the last one represents our articulations", and
the trunk "using 4 points (hips and shoulders)". Here:

* a limb (upper arm, forearm, thigh, shin, neck) is a chain of ``n`` spheres whose centres
  are evenly spaced from joint A to joint B (the first on A, the last on B) and whose radii
  are interpolated linearly from ``r_A`` to ``r_B``;
* an extremity (hand, foot) is a short chain starting on its joint and running ``length`` mm
  along a direction: the forearm direction (elbow to hand) for the hand, the body's facing
  direction for the foot (CAD-60 has no finger or toe joint);
* the torso is a ``rows x cols`` grid of spheres filling the quadrilateral of the two
  shoulders and the two hips (bilinear interpolation; radii interpolated from the
  shoulder row to the hip row);
* the head is one sphere centred on the HEAD joint.

Every sphere centre is a fixed linear combination of the 15 CAD-60 joints (plus, for the
extremities, a fixed length along a unit direction), so a whole batch is one matrix product:
``body_spheres(joints_3d (B, 15, 3), spec) -> centres (B, S, 3), radii (B, S), part_id (S,)``.
The layout (joints, sphere counts, radii) is data: a mapping read from YAML
(``configs/body/polisphere.yaml``, :func:`load_polisphere_layout`), see :func:`polisphere_spec`.

Rendering (the paper's Figures 3, 4 and 8) is exact ray casting: a pixel ``(u, v)`` (0-based
centre) looks along ``d = ((u - cx)/fx, (v - cy)/fy, 1)``; a sphere ``(c, r)`` is hit at the
smallest root ``t`` of ``|t d - c|^2 = r^2`` and the depth is ``z = t`` (Kinect depth is the
z coordinate, not the range). Only each sphere's exact projected bounding box is
rasterised (all spheres at once, vectorised), and a z-buffer keeps the nearest hit.

Frames and units: points in mm in the camera frame, x right, y down, z forward (project
convention, ARCHITECTURE.md). The left/right convention is anatomical: for a person facing
the camera, LEFT_SHOULDER lies at larger x than RIGHT_SHOULDER, and the facing direction is
``normalize(cross(down, left))`` with ``left = l_shoulder - r_shoulder``,
``down = mid_hips - mid_shoulders``.

The package's modules: :mod:`.spec` (the layout), :mod:`.spheres` (posed spheres,
:class:`PolisphereBody`), :mod:`.rendering` and :mod:`.collisions`.

"""

from __future__ import annotations

from dpm4d_torch.kinematics.polisphere.spec import (  # noqa: F401  (the names callers and tests import from here)
    _ADJACENT,
    body_polisphere_spec,
    _cad60_joint_names,
    _count,
    _joint_index,
    load_polisphere_layout,
    load_polisphere_spec,
    polisphere_layout_path,
    _num,
    PART_NAMES,
    polisphere_spec,
    PolisphereSpec,
    _radii,
    _radius,
)
from dpm4d_torch.kinematics.polisphere.rendering import (  # noqa: F401
    articulation_colours,
    _check_hw,
    _check_spheres,
    _hits,
    _intrinsics,
    overlay,
    part_colours,
    PolisphereHits,
    PolisphereRender,
    _rasterise,
    render,
    _render,
    render_depth,
    render_hits,
    shade,
    sphere_boxes,
    _sphere_boxes,
)
from dpm4d_torch.kinematics.polisphere.collisions import (  # noqa: F401
    collision_pairs,
    _collision_pairs,
    collisions,
)
from dpm4d_torch.kinematics.polisphere.spheres import (  # noqa: F401
    body_spheres,
    _body_spheres,
    _facing,
    PolisphereBody,
)


__all__ = [
    "PART_NAMES",
    "PolisphereSpec",
    "PolisphereBody",
    "PolisphereRender",
    "polisphere_spec",
    "load_polisphere_spec",
    "load_polisphere_layout",
    "polisphere_layout_path",
    "body_polisphere_spec",
    "body_spheres",
    "sphere_boxes",
    "render",
    "render_hits",
    "PolisphereHits",
    "render_depth",
    "shade",
    "overlay",
    "part_colours",
    "articulation_colours",
    "collision_pairs",
    "collisions",
]
