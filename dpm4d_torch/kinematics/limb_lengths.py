"""Per-subject link lengths from a video's lifted joints (running robust statistics).

The 2-D parts give shoulders, hands, hips and feet, not elbows or knees, so the link
lengths ``a2`` (upper arm / thigh) and ``a3`` (forearm / shin) are not observed directly.
What is observed, frame by frame, is the base -> end distance ``L = |hand - shoulder|``
(``|foot - hip|``), and ``L <= a2 + a3`` always, with equality when the limb is straight:

* ``total_obs`` = a high quantile (default 0.95) of ``L`` over a sliding window of frames,
  pooled over the left and right limb (a body is symmetric), robust to depth outliers;
* ``total_prior`` = the body model's ``(a2 + a3) / torso length`` ratio times the median
  observed torso length (mid-shoulders to mid-hips), for limbs that never straighten.

The estimate is ``max(total_obs, total_prior)`` once ``min_frames`` distances were seen
(a limb can be bent all the time, but never longer than it is), else ``total_prior``
(else the body's own lengths); it is split into ``a2, a3`` with the body's ratio
``a2 / (a2 + a3)``.
"""

from __future__ import annotations

from collections import deque

import torch

from dpm4d_torch._validation import check_positive, check_tensor
from dpm4d_torch.kinematics.body import BodyModel, load_body

__all__ = ["LimbLengthEstimator"]


class LimbLengthEstimator:
    """Running robust estimate of the four limbs' ``[a2, a3]`` (mm) over a video.

    Args:
        body: the body model giving the proportions and the CAD-60 joint layout
            (default ``load_body("default")``).
        window: frames kept (a sliding window; older frames are forgotten).
        quantile: quantile of the base -> end distance taken as the stretched length.
        min_frames: distances needed per limb kind before the observation is used.

    Example:
        >>> body = load_body("default")
        >>> est = LimbLengthEstimator(body, min_frames=1)
        >>> root = torch.eye(4, dtype=torch.float64).expand(3, 4, 4).clone()
        >>> joints_3d = body.pose(root, body.sample_q(3, torch.Generator().manual_seed(0)))
        >>> est.update(joints_3d)          # (B, 15, 3) mm, NaN where not lifted
        >>> body.with_limb_lengths(est.lengths()).limb_lengths.shape
        torch.Size([4, 2])
    """

    def __init__(self, body: BodyModel | None = None, window: int = 900, quantile: float = 0.95, min_frames: int = 10):
        self.body = load_body("default") if body is None else body
        check_positive(window, "window")
        check_positive(min_frames, "min_frames")
        if not 0.0 < float(quantile) <= 1.0:
            raise ValueError(f"quantile: expected a value in (0, 1], got {quantile}")
        self.quantile = float(quantile)
        self.min_frames = int(min_frames)
        self._dist = [deque(maxlen=2 * int(window)) for _ in range(2)]  # arms, legs (both sides pooled)
        self._torso = deque(maxlen=int(window))
        L = self.body.limb_lengths
        o = {n: i for i, n in enumerate(self.body.joint_order)}
        J = self.body.bases[:, :3, 3]  # (4, 3) shoulders / hips in the torso frame
        torso = (0.5 * (J[2] + J[3]) - 0.5 * (J[0] + J[1])).norm()
        self._ratio_total = (L.sum(-1) / torso)  # (4,)
        self._split = L[:, 0] / L.sum(-1)  # (4,)
        self._o = o

    def update(self, joints_3d: torch.Tensor) -> None:
        """Add frames: ``joints_3d (B, 15, 3)`` mm (CAD-60 order), NaN where not lifted."""
        J = check_tensor(joints_3d, "joints_3d", ["B", len(self.body.joint_order), 3], floating=True)
        J = J.detach().to(torch.float64).cpu()
        lj = self.body.limb_joints
        d = (J[:, lj[:, 2]] - J[:, lj[:, 0]]).norm(dim=-1)  # (B, 4)
        for kind, limbs in ((0, (0, 1)), (1, (2, 3))):
            v = d[:, list(limbs)].flatten()
            self._dist[kind].extend(v[torch.isfinite(v)].tolist())
        o = self._o
        sh = 0.5 * (J[:, o["LEFT_SHOULDER"]] + J[:, o["RIGHT_SHOULDER"]])
        hp = 0.5 * (J[:, o["LEFT_HIP"]] + J[:, o["RIGHT_HIP"]])
        t = (hp - sh).norm(dim=-1)
        self._torso.extend(t[torch.isfinite(t)].tolist())

    def count(self) -> tuple[int, int]:
        """Distances held for (arms, legs)."""
        return len(self._dist[0]), len(self._dist[1])

    def lengths(self) -> torch.Tensor:
        """``(4, 2)`` float64 ``[a2, a3]`` mm per limb (left arm, right arm, left leg, right leg)."""
        total = self.body.limb_lengths.sum(-1).clone()
        if len(self._torso) >= self.min_frames:
            torso = torch.tensor(list(self._torso), dtype=torch.float64).median()
            total = self._ratio_total * torso
        for kind, limbs in ((0, [0, 1]), (1, [2, 3])):
            if len(self._dist[kind]) >= self.min_frames:
                obs = torch.quantile(torch.tensor(list(self._dist[kind]), dtype=torch.float64), self.quantile)
                total[limbs] = torch.maximum(total[limbs], obs)
        return torch.stack([total * self._split, total * (1 - self._split)], -1)

    def reset(self) -> None:
        """Forget all frames (a new subject)."""
        for q in self._dist:
            q.clear()
        self._torso.clear()
