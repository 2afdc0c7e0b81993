"""kinematics: the articulated body and its DH kinematics (paper §2.4-2.5, Algorithm 1 lines 11-12).

* :mod:`.dh` — batched forward kinematics of a 6-joint DH limb (eqs. 7-8), the
  pytorch-kinematics chain of a DH table.
* :mod:`.ik` — closed-form inverse kinematics (eqs. 9-16, corrected), branches, reach flags.
* :mod:`.body` — :class:`~.body.BodyModel` (``configs/body/*.yaml``): torso, four limbs,
  limits, sampling, ``pose`` in CAD-60 joint order.
* :mod:`.polisphere` — spheres along the body, depth/overlay rendering, collisions.
* :mod:`.lifting` — 2-D parts + depth -> 3-D joints, elbows/knees by IK scored by depth.
* :mod:`.limb_lengths` — per-subject link lengths over a video.

Submodules are imported on use (``from dpm4d_torch.kinematics import ik``).
"""
