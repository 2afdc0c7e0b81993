"""Pose-estimation metrics of the paper's section 3: PCK, APK and the mean joint error.

Martinez et al. (VISIGRAPP 2017), section 3, after Yang & Ramanan (PAMI 2013):

- **PCK** (percentage of correct keypoints): for each test image the pose of its top
  detection; a joint is correct if it lies within ``alpha * max(h, w)`` pixels of the truth,
  ``h, w`` the height and width of the true person's tight box.
- **APK** (average precision of keypoints): every joint is an object class; all detections
  of the test set are ranked by score and each proposes its joint; precision-recall as in
  PASCAL VOC (Everingham et al. 2010) with the same ``alpha * max(h, w)`` criterion.
- **Error**: per joint, the mean distance between prediction and truth over all frames
  (pixels in 2-D; millimetres where the truth is 3-D).

Conventions, everywhere here:
    - Points are ``(..., J, D)`` with ``D = 2`` (pixels, 0-based, x right, y down) or
      ``D = 3`` (mm, camera frame). ``J`` joints in a dataset's order (``cad60``: 15,
      ``parse``: 14; ``configs/skeleton/joint_sets/``).
    - ``visible`` ``(N, J)`` bool: joints of the truth to count. Invisible joints (and
      non-finite true joints) are left out of every metric: they are neither hits nor misses
      for PCK, neither positives nor (for detections matched to them) false positives for
      APK, and not averaged into the error.
    - A non-finite predicted joint (no detection; a joint the model has no part for) is a
      miss for PCK, proposes nothing for APK and is left out of the error mean.
    - ``max(h, w)`` of a box ``x1 y1 x2 y2`` is ``max(x2 - x1, y2 - y1)`` (continuous
      coordinates, no "+1"); "within" is ``distance <= alpha * max(h, w)``.
    - All arithmetic is float64 whatever the input dtype; results are float64 tensors,
      percent for PCK/APK.

Grouping (:func:`group_joints`): left and right are averaged into the seven columns
``head, shoulder, elbow, wrist, hip, knee, ankle`` (CAD-60's hands and feet are the wrist
and ankle columns); ``mean`` is the mean of the paper's five columns (head, shoulder,
wrist, hip, ankle; Tables 1-3), ``mean_all`` of all seven.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch

from dpm4d_torch._validation import check_positive, check_tensor, check_tensor_list
from dpm4d_torch.model.skeleton import load_joint_set

__all__ = [
    "GROUPS",
    "PAPER_GROUPS",
    "PRCurve",
    "tight_boxes",
    "box_scale",
    "select_top_detection",
    "pck",
    "precision_recall",
    "apk",
    "voc_ap",
    "joint_errors",
    "joint_coverage",
    "group_joints",
]

#: The seven evaluation columns (left and right joints averaged).
GROUPS = ("head", "shoulder", "elbow", "wrist", "hip", "knee", "ankle")
#: The columns of the paper's Tables 1-3 (``mean`` is over these).
PAPER_GROUPS = ("head", "shoulder", "wrist", "hip", "ankle")

_F = torch.float64


# ----------------------------------------------------------------------------------------
# boxes
# ----------------------------------------------------------------------------------------
def tight_boxes(points: torch.Tensor, visible: torch.Tensor | None = None) -> torch.Tensor:
    """The tight box around each pose's (visible, finite) joints.

    Args:
        points: ``(N, J, D)`` with ``D >= 2``, x and y first (pixels).
        visible: ``(N, J)`` bool or ``None`` (all).

    Returns:
        ``(N, 4)`` float64 ``x1 y1 x2 y2``; NaN rows for poses with no usable joint.
    """
    points = check_tensor(points, "points", ["N", "J", "D"], floating=True)
    vis = _visible(visible, points.shape[0], points.shape[1], "visible")
    return _tight_boxes(points.to(_F)[..., :2], vis)


def _tight_boxes(xy: torch.Tensor, vis: torch.Tensor) -> torch.Tensor:
    ok = (vis & torch.isfinite(xy).all(-1)).unsqueeze(-1)  # (N, J, 1)
    inf = torch.tensor(float("inf"), dtype=xy.dtype, device=xy.device)
    lo = torch.where(ok, xy, inf).amin(dim=1)
    hi = torch.where(ok, xy, -inf).amax(dim=1)
    box = torch.cat((lo, hi), dim=-1)
    return box.masked_fill(~ok.any(dim=1), float("nan"))


def box_scale(boxes: torch.Tensor) -> torch.Tensor:
    """``max(h, w)`` of boxes ``(..., 4)`` ``x1 y1 x2 y2``: ``max(x2 - x1, y2 - y1)`` (float64)."""
    boxes = check_tensor(boxes, "boxes", None, floating=True)
    if boxes.shape[-1] != 4:
        raise ValueError(f"boxes: expected last dimension 4 (x1 y1 x2 y2), got shape {tuple(boxes.shape)}")
    return _box_scale(boxes.to(_F))


def _box_scale(b: torch.Tensor) -> torch.Tensor:
    return torch.maximum(b[..., 2] - b[..., 0], b[..., 3] - b[..., 1])


def _visible(visible: torch.Tensor | None, n: int, j: int, name: str) -> torch.Tensor:
    if visible is None:
        return torch.ones(n, j, dtype=torch.bool)
    v = check_tensor(visible, name, [n, j], nonempty=False)
    if v.dtype != torch.bool:
        raise ValueError(f"{name}: expected a bool tensor, got dtype {v.dtype}")
    return v.cpu()


def select_top_detection(dets: torch.Tensor, scores: torch.Tensor, box: torch.Tensor) -> int:
    """The detection PCK evaluates: the highest-scoring one that overlaps the person's box.

    A detection overlaps the box when the tight box around its finite joints and ``box``
    share a positive area (touching edges do not count). Ties in score: the lower index.

    Args:
        dets: ``(D, J, 2)`` detections' joints (pixels); ``D`` may be 0.
        scores: ``(D,)`` their scores.
        box: ``(4,)`` the true person's box ``x1 y1 x2 y2``.

    Returns:
        The 0-based index into ``dets``, or ``-1`` if none overlaps.
    """
    dets = check_tensor(dets, "dets", ["D", "J", "C"], floating=True, nonempty=False)
    scores = check_tensor(scores, "scores", [dets.shape[0]], floating=True, nonempty=False)
    box = check_tensor(box, "box", [4], floating=True)
    if dets.shape[0] == 0:
        return -1
    db = _tight_boxes(dets.to(_F)[..., :2].cpu(), torch.ones(dets.shape[:2], dtype=torch.bool))
    b = box.to(_F).cpu()
    w = torch.minimum(db[:, 2], b[2]) - torch.maximum(db[:, 0], b[0])
    h = torch.minimum(db[:, 3], b[3]) - torch.maximum(db[:, 1], b[1])
    ok = (w > 0) & (h > 0)  # NaN boxes compare False
    if not bool(ok.any()):
        return -1
    s = torch.where(ok, scores.to(_F).cpu(), torch.tensor(-float("inf"), dtype=_F))
    best = s.max()
    return int(torch.nonzero(ok & (s == best))[0, 0])


# ----------------------------------------------------------------------------------------
# PCK
# ----------------------------------------------------------------------------------------
def pck(
    pred: torch.Tensor,
    gt: torch.Tensor,
    boxes: torch.Tensor | None = None,
    alpha: float = 0.1,
    visible: torch.Tensor | None = None,
) -> torch.Tensor:
    """Percentage of correct keypoints per joint (section 3).

    Args:
        pred: ``(N, J, 2)`` the evaluated pose per image (its top detection, see
            :func:`select_top_detection`), pixels; non-finite = no prediction (a miss).
        gt: ``(N, J, 2)`` the truth, pixels.
        boxes: ``(N, 4)`` ``x1 y1 x2 y2`` of the true person (its tight box), or ``None``
            to use the tight box around the visible true joints (:func:`tight_boxes`).
        alpha: the threshold factor (the paper uses 0.1 and 0.2).
        visible: ``(N, J)`` bool, truth joints to count (``None``: all finite ones).

    Returns:
        ``(J,)`` float64 percent: hits / counted joints; NaN where a joint is never counted.

    Example:
        >>> pred = torch.tensor([[[10.0, 10.0], [50.0, 52.0]]])   # (N, J, 2) pixels
        >>> gt = torch.tensor([[[10.0, 11.0], [50.0, 80.0]]])
        >>> pck(pred, gt, torch.tensor([[0.0, 0.0, 100.0, 100.0]]), alpha=0.1)   # hit within 10 px
        tensor([100.,   0.], dtype=torch.float64)
    """
    pred, gt, vis = _pair(pred, gt, visible)
    check_positive(alpha, "alpha")
    n = gt.shape[0]
    if boxes is None:
        b = _tight_boxes(gt, vis)
    else:
        b = check_tensor(boxes, "boxes", [n, 4], floating=True).to(_F).cpu()
    thr = float(alpha) * _box_scale(b)  # (N,)
    dist = torch.linalg.vector_norm(pred - gt, dim=-1)  # (N, J), NaN where pred missing
    hit = (dist <= thr.unsqueeze(1)) & vis
    counted = vis.sum(0)
    return 100.0 * hit.sum(0).to(_F) / counted.to(_F)


def _pair(pred, gt, visible) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    gt = check_tensor(gt, "gt", ["N", "J", "D"], floating=True)
    pred = check_tensor(pred, "pred", list(gt.shape), floating=True)
    vis = _visible(visible, gt.shape[0], gt.shape[1], "visible")
    gt = gt.to(_F).cpu()
    vis = vis & torch.isfinite(gt).all(-1)
    return pred.to(_F).cpu(), gt, vis


# ----------------------------------------------------------------------------------------
# APK
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PRCurve:
    """One joint's precision-recall curve over the ranked, pooled detections.

    Attributes:
        precision, recall: ``(K,)`` float64 in [0, 1], one point per ranked detection that
            counts (true or false positive), best score first.
        ap: average precision in percent (:func:`voc_ap`).
        positives: number of counted true joints (the recall denominator).
    """

    precision: torch.Tensor
    recall: torch.Tensor
    ap: float
    positives: int


def voc_ap(recall: torch.Tensor, precision: torch.Tensor) -> float:
    """Average precision: the area under the monotone precision envelope (PASCAL VOC 2010+).

    ``mrec = [0, recall, 1]``, ``mpre = [0, precision, 0]``; the envelope makes ``mpre``
    non-increasing from the right (``mpre[i] = max(mpre[i], mpre[i+1])``); the area is the
    sum of ``(mrec[i+1] - mrec[i]) * mpre[i+1]`` where recall changes. This is what Yang &
    Ramanan's APK evaluation uses (not the VOC2007 11-point interpolation).

    Args:
        recall, precision: ``(K,)`` along the ranking (recall non-decreasing).

    Returns:
        AP in [0, 1] (a Python float); 0 for an empty curve.
    """
    recall = check_tensor(recall, "recall", ["K"], floating=True, nonempty=False).to(_F).cpu()
    precision = check_tensor(precision, "precision", [recall.shape[0]], floating=True, nonempty=False).to(_F).cpu()
    return _voc_ap(recall, precision)


def _voc_ap(rec: torch.Tensor, prec: torch.Tensor) -> float:
    if rec.numel() == 0:
        return 0.0
    z, o = torch.zeros(1, dtype=_F), torch.ones(1, dtype=_F)
    mrec = torch.cat((z, rec, o))
    mpre = torch.cat((z, prec, z))
    # envelope: running max from the right
    mpre = torch.flip(torch.cummax(torch.flip(mpre, [0]), 0).values, [0])
    step = mrec[1:] != mrec[:-1]
    return float(((mrec[1:] - mrec[:-1]) * mpre[1:])[step].sum())


def _per_image(dets, scores, gt, gt_boxes, visible):
    """Normalise the APK inputs to per-image float64 CPU lists (validated)."""
    dets = check_tensor_list(list(dets) if isinstance(dets, torch.Tensor) else dets, "dets", ["D", "J", "C"], floating=True)
    n = len(dets)
    scores = check_tensor_list(list(scores) if isinstance(scores, torch.Tensor) else scores, "scores", ["D"], length=n, floating=True)
    for i, (d, s) in enumerate(zip(dets, scores)):
        if d.shape[0] != s.shape[0]:
            raise ValueError(f"scores[{i}]: {s.shape[0]} scores for {d.shape[0]} detections (dets[{i}])")
    if isinstance(gt, torch.Tensor):  # (N, J, C): one person per image
        check_tensor(gt, "gt", [n, "J", "C"], floating=True)
        gt = [g.unsqueeze(0) for g in gt]
        if gt_boxes is not None:
            check_tensor(gt_boxes, "gt_boxes", [n, 4], floating=True)
            gt_boxes = [b.unsqueeze(0) for b in gt_boxes]
        if visible is not None:
            check_tensor(visible, "visible", [n, gt[0].shape[1]], nonempty=False)
            visible = [v.unsqueeze(0) for v in visible]
    gt = check_tensor_list(gt, "gt", ["G", "J", "C"], length=n, floating=True)
    J = gt[0].shape[1] if n else 0
    C = gt[0].shape[2] if n else 0
    for i, g in enumerate(gt):
        if g.shape[1:] != (J, C):
            raise ValueError(f"gt[{i}]: expected (G, {J}, {C}), got {tuple(g.shape)}")
        if dets[i].shape[1:] != (J, C):
            raise ValueError(f"dets[{i}]: expected (D, {J}, {C}) like gt, got {tuple(dets[i].shape)}")
    if gt_boxes is not None:
        gt_boxes = check_tensor_list(gt_boxes, "gt_boxes", ["G", 4], length=n, floating=True)
        for i, (g, b) in enumerate(zip(gt, gt_boxes)):
            if b.shape[0] != g.shape[0]:
                raise ValueError(f"gt_boxes[{i}]: {b.shape[0]} boxes for {g.shape[0]} people (gt[{i}])")
    if visible is not None:
        visible = check_tensor_list(visible, "visible", ["G", J], length=n)
        for i, (g, v) in enumerate(zip(gt, visible)):
            if v.dtype != torch.bool or v.shape[0] != g.shape[0]:
                raise ValueError(f"visible[{i}]: expected bool ({g.shape[0]}, {J}), got {v.dtype} {tuple(v.shape)}")
    out = []
    for i in range(n):
        g = gt[i].to(_F).cpu()
        v = torch.ones(g.shape[:2], dtype=torch.bool) if visible is None else visible[i].cpu()
        v = v & torch.isfinite(g).all(-1)
        b = _tight_boxes(g[..., :2], v) if gt_boxes is None else gt_boxes[i].to(_F).cpu()
        out.append((dets[i].to(_F).cpu(), scores[i].to(_F).cpu(), g, v, b))
    return out, J


def precision_recall(
    dets: Sequence[torch.Tensor] | torch.Tensor,
    scores: Sequence[torch.Tensor] | torch.Tensor,
    gt: Sequence[torch.Tensor] | torch.Tensor,
    gt_boxes: Sequence[torch.Tensor] | torch.Tensor | None = None,
    alpha: float = 0.1,
    visible: Sequence[torch.Tensor] | torch.Tensor | None = None,
) -> list[PRCurve]:
    """Per-joint precision-recall curves of the APK evaluation (section 3).

    Per image ``i``: ``dets[i]`` ``(D_i, J, 2)`` every detection's joints, ``scores[i]``
    ``(D_i,)``, ``gt[i]`` ``(G_i, J, 2)`` the true people, ``gt_boxes[i]`` ``(G_i, 4)`` their
    boxes (``None``: tight boxes around their visible joints), ``visible[i]`` ``(G_i, J)``.
    Tensors ``gt (N, J, 2)``, ``gt_boxes (N, 4)``, ``visible (N, J)`` mean one person per
    image.

    The procedure, per joint ``j``:

    1. Each detection is matched to the nearest true person of its image: the smallest
       mean distance over the joints finite in the detection and visible in the person
       (no such joint, or no person: unmatched).
    2. All detections of the test set are ranked by score, descending; equal scores keep
       the order of the input (image by image, detection by detection), a stable sort.
    3. Going down the ranking, a detection with a non-finite joint ``j`` proposes nothing
       and is skipped. One matched to a person whose joint ``j`` is not visible is
       ignored (neither true nor false positive, like VOC's "difficult" objects). Else it
       is a true positive if its joint ``j`` lies within ``alpha * max(h, w)`` of that
       person's joint ``j`` (``h, w`` of that person's box) and that person's joint ``j``
       has not been claimed by a higher-ranked detection (it then claims it); otherwise a
       false positive (unmatched detections are false positives).
    4. Precision and recall along the ranking, recall over the counted true joints ``j``.

    Returns:
        ``J`` :class:`PRCurve` (AP in percent; :func:`voc_ap`).
    """
    check_positive(alpha, "alpha")
    images, J = _per_image(dets, scores, gt, gt_boxes, visible)
    a = float(alpha)
    # Pool the detections: per detection its image, matched person (global id or -1), the
    # distance of each joint to that person's joint, its threshold and visibility.
    all_scores, all_person, all_dist, all_thr, all_vis, all_prop = [], [], [], [], [], []
    npos = torch.zeros(J, dtype=torch.long)
    offset = 0
    for d, s, g, v, b in images:
        npos += v.sum(0)
        D, G = d.shape[0], g.shape[0]
        if D == 0:
            offset += G
            continue
        prop = torch.isfinite(d).all(-1)  # (D, J) the detection proposes joint j
        if G == 0:
            person = torch.full((D,), -1, dtype=torch.long)
            dist = torch.full((D, J), float("nan"), dtype=_F)
            thr = torch.full((D,), float("nan"), dtype=_F)
            pvis = torch.zeros(D, J, dtype=torch.bool)
        else:
            pd = torch.linalg.vector_norm(d.unsqueeze(1) - g.unsqueeze(0), dim=-1)  # (D, G, J)
            both = prop.unsqueeze(1) & v.unsqueeze(0)  # (D, G, J)
            cnt = both.sum(-1)
            mean = torch.where(both, pd, torch.zeros((), dtype=_F)).sum(-1) / cnt.clamp(min=1)
            mean = mean.masked_fill(cnt == 0, float("inf"))
            best = mean.argmin(dim=1)  # ties: the lower person index
            matched = torch.isfinite(mean.gather(1, best.unsqueeze(1)).squeeze(1))
            person = torch.where(matched, best + offset, torch.full_like(best, -1))
            ar = torch.arange(D)
            dist = pd[ar, best]  # (D, J)
            thr = a * _box_scale(b)[best]
            pvis = v[best] & matched.unsqueeze(1)
        all_scores.append(s)
        all_person.append(person)
        all_dist.append(dist)
        all_thr.append(thr)
        all_vis.append(pvis)
        all_prop.append(prop)
        offset += G
    if not all_scores:
        return [PRCurve(torch.zeros(0, dtype=_F), torch.zeros(0, dtype=_F), 0.0, int(npos[j])) for j in range(J)]
    sc = torch.cat(all_scores)
    order = torch.sort(sc, descending=True, stable=True).indices
    person = torch.cat(all_person)[order]
    dist = torch.cat(all_dist)[order]
    thr = torch.cat(all_thr)[order]
    pvis = torch.cat(all_vis)[order]
    prop = torch.cat(all_prop)[order]
    matched = person >= 0
    rank = torch.arange(order.numel())
    curves = []
    for j in range(J):
        counts = prop[:, j] & ~(matched & ~pvis[:, j])  # proposes j and is not ignored
        close = matched & pvis[:, j] & (dist[:, j] <= thr)
        cand = counts & close
        # the first candidate (in rank order) per person claims the joint
        key = torch.where(cand, person, torch.full_like(person, offset))
        first = torch.full((offset + 1,), order.numel(), dtype=torch.long)
        first = first.scatter_reduce(0, key, rank, reduce="amin")
        tp = cand & (rank == first[key])
        tp = tp[counts].to(_F)
        fp = 1.0 - tp
        ctp, cfp = torch.cumsum(tp, 0), torch.cumsum(fp, 0)
        P = int(npos[j])
        rec = ctp / P if P > 0 else torch.full_like(ctp, float("nan"))
        prec = ctp / (ctp + cfp)
        ap = 100.0 * _voc_ap(rec, prec) if P > 0 else float("nan")
        curves.append(PRCurve(prec, rec, ap, P))
    return curves


def apk(
    dets: Sequence[torch.Tensor] | torch.Tensor,
    scores: Sequence[torch.Tensor] | torch.Tensor,
    gt: Sequence[torch.Tensor] | torch.Tensor,
    gt_boxes: Sequence[torch.Tensor] | torch.Tensor | None = None,
    alpha: float = 0.1,
    visible: Sequence[torch.Tensor] | torch.Tensor | None = None,
) -> torch.Tensor:
    """Average precision of keypoints per joint, percent (section 3).

    Arguments and procedure as :func:`precision_recall`.

    Returns:
        ``(J,)`` float64 percent; NaN for a joint with no counted true joint.
    """
    curves = precision_recall(dets, scores, gt, gt_boxes, alpha, visible)
    return torch.tensor([c.ap for c in curves], dtype=_F)


# ----------------------------------------------------------------------------------------
# error
# ----------------------------------------------------------------------------------------
def joint_errors(pred: torch.Tensor, gt: torch.Tensor, visible: torch.Tensor | None = None) -> torch.Tensor:
    """Mean distance per joint between prediction and truth over all frames (section 3).

    Args:
        pred: ``(N, J, D)`` predictions (pixels for ``D = 2``, mm for ``D = 3``).
        gt: ``(N, J, D)`` the truth, same units.
        visible: ``(N, J)`` bool truth joints to count (``None``: all finite ones).

    Returns:
        ``(J,)`` float64 mean Euclidean distance over the frames where the joint is counted
        and predicted (finite); NaN where there is none.
    """
    pred, gt, vis = _pair(pred, gt, visible)
    dist = torch.linalg.vector_norm(pred - gt, dim=-1)
    use = vis & torch.isfinite(dist)
    total = torch.where(use, dist, torch.zeros((), dtype=_F)).sum(0)
    return total / use.sum(0).to(_F)


def joint_coverage(pred: torch.Tensor, gt: torch.Tensor, visible: torch.Tensor | None = None) -> torch.Tensor:
    """Percent of the counted true joints that have a prediction, per joint.

    :func:`joint_errors` averages over the predicted joints only, so a method that leaves a
    joint NaN (a limb that cannot be lifted: ``kinematics.lifting``) is not charged for it
    there; this is the share it gave, to read beside the errors.

    Args:
        pred: ``(N, J, D)`` predictions, NaN where none is given.
        gt: ``(N, J, D)`` the truth.
        visible: ``(N, J)`` bool truth joints to count (``None``: all finite ones).

    Returns:
        ``(J,)`` float64 ``100 ·`` (counted joints with a finite prediction) / (counted
        joints); NaN where none is counted.
    """
    pred, gt, vis = _pair(pred, gt, visible)
    given = vis & torch.isfinite(pred).all(-1)
    return 100.0 * given.sum(0).to(_F) / vis.sum(0).to(_F)


# ----------------------------------------------------------------------------------------
# grouping
# ----------------------------------------------------------------------------------------
def _joint_groups(joint_set: str | None, J: int) -> tuple[str, tuple[str | None, ...]]:
    if joint_set is None:
        joint_set = {15: "cad60", 14: "parse"}.get(J)
        if joint_set is None:
            raise ValueError(f"per_joint: {J} joints; pass joint_set (known sets: cad60 = 15, parse = 14 joints)")
    js = load_joint_set(joint_set)
    if js.num_joints != J:
        raise ValueError(f"per_joint: {J} values, joint set {js.name!r} has {js.num_joints} joints")
    return js.name, js.groups


def group_joints(per_joint: torch.Tensor | Sequence[float], joint_set: str | None = None) -> dict[str, float]:
    """Average a per-joint vector into the paper's columns.

    Args:
        per_joint: ``(J,)`` values in a joint set's order (PCK, APK, errors).
        joint_set: ``"cad60"`` or ``"parse"`` (``configs/skeleton/joint_sets/``); ``None``
            picks it from ``J`` (15: cad60, 14: parse).

    Returns:
        ``{"head", "shoulder", "elbow", "wrist", "hip", "knee", "ankle", "mean",
        "mean_all"}`` -> float. A column is the mean of its joints that are not NaN (left
        and right), NaN if all are; ``mean`` is the mean of head, shoulder, wrist, hip and
        ankle (the paper's tables), ``mean_all`` of all seven; NaN if any of its columns is.
    """
    v = per_joint if isinstance(per_joint, torch.Tensor) else torch.tensor(list(per_joint), dtype=_F)
    v = check_tensor(v, "per_joint", ["J"], floating=True).to(_F).cpu()
    _, groups = _joint_groups(joint_set, v.shape[0])
    out: dict[str, float] = {}
    for g in GROUPS:
        idx = [k for k, name in enumerate(groups) if name == g]
        vals = v[idx] if idx else torch.zeros(0, dtype=_F)
        vals = vals[~torch.isnan(vals)]
        out[g] = float(vals.mean()) if vals.numel() else float("nan")
    out["mean"] = float(torch.tensor([out[g] for g in PAPER_GROUPS], dtype=_F).mean())
    out["mean_all"] = float(torch.tensor([out[g] for g in GROUPS], dtype=_F).mean())
    return out
