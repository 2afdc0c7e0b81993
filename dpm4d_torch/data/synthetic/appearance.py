"""The person's appearance: skin, shirt, trousers and shoes on the polisphere's surface."""

from __future__ import annotations

import math

import torch

from dpm4d_torch.kinematics import polisphere as ps
from dpm4d_torch.data.synthetic.subjects import SyntheticSubject
from dpm4d_torch.data.synthetic.room import _value_noise


_SKIN_PARTS = ("head", "neck", "left_hand", "right_hand")
_SHIRT_PARTS = ("torso", "left_upper_arm", "right_upper_arm", "left_forearm", "right_forearm")
_TROUSER_PARTS = ("left_thigh", "left_shin", "right_thigh", "right_shin")
_SHOE_PARTS = ("left_foot", "right_foot")


def _person_albedo(subject: SyntheticSubject, hits: ps.PolisphereHits, root_cam: torch.Tensor,
                   head_centre: torch.Tensor, head_radius: torch.Tensor, head_rot: torch.Tensor) -> torch.Tensor:
    """Albedo ``(N, 3)`` of the covered pixels: clothes textured in the torso frame (so the
    texture moves with the body), skin, hair on the top and back of the head, shoes."""
    dt = hits.points.dtype
    b, P, part = hits.batch, hits.points, hits.part
    R, t = root_cam[b, :3, :3].to(dt), root_cam[b, :3, 3].to(dt)
    L = ((P - t).unsqueeze(-2) @ R).squeeze(-2)  # torso frame: x left, y down, z back
    lx, ly, lz = L.unbind(-1)
    per = float(subject.period)

    def c(v):
        return torch.tensor(v, dtype=dt)

    shirt, shirt2 = c(subject.shirt), c(subject.shirt2)
    if subject.texture == "stripes":
        m = (torch.sin(2 * math.pi * ly / per) > 0).unsqueeze(-1)
        shirt_col = torch.where(m, shirt, shirt2)
    elif subject.texture == "checks":
        m = ((torch.sin(2 * math.pi * ly / per) > 0) ^ (torch.sin(2 * math.pi * (lx + lz) / per) > 0)).unsqueeze(-1)
        shirt_col = torch.where(m, shirt, 0.6 * shirt + 0.4 * shirt2)
    elif subject.texture == "noise":
        n = (_value_noise(lx / per, ly / per, float(subject.index)) * 0.7
             + 0.3 * _value_noise(lz / per, ly / per, 3.0)).unsqueeze(-1)
        shirt_col = shirt * (1 - n) + shirt2 * n
    else:
        shirt_col = shirt * (0.93 + 0.07 * _value_noise(lx / 20.0, ly / 20.0, 1.0)).unsqueeze(-1)
    trousers = c(subject.trousers) * (0.9 + 0.1 * _value_noise(lx / 15.0, ly / 60.0, 5.0)).unsqueeze(-1)
    N = P.shape[0]
    cands = torch.stack([shirt_col, trousers, c(subject.skin).expand(N, 3), c(subject.shoes).expand(N, 3),
                         c(subject.hair).expand(N, 3)])  # (5, N, 3)
    cat = torch.zeros(len(ps.PART_NAMES), dtype=torch.int64)
    for name in _TROUSER_PARTS:
        cat[ps.PART_NAMES.index(name)] = 1
    for name in _SKIN_PARTS + (("left_forearm", "right_forearm") if subject.short_sleeves else ()):
        cat[ps.PART_NAMES.index(name)] = 2
    for name in _SHOE_PARTS:
        cat[ps.PART_NAMES.index(name)] = 3
    k = cat[part]
    # hair: the top and back of the head
    rel = P - head_centre.to(dt)[b]
    Rh = head_rot.to(dt)[b]  # the head's frame (turns with the head): y down, z to the back
    up = -Rh[:, :, 1]
    back = Rh[:, :, 2]
    hr = head_radius.to(dt)[b]
    hair = (part == ps.PART_NAMES.index("head")) & (((rel * up).sum(-1) > 0.3 * hr) | ((rel * back).sum(-1) > -0.1 * hr))
    k = torch.where(hair, torch.full_like(k, 4), k)
    return cands[k, torch.arange(N)]
