"""The MSER foreground of one depth frame (steps 1-8 of :mod:`dpm4d_torch.segmentation.mser`'s
module doc): the settings, the 8-bit mapping, the floor, the regions, the person rule, the
holes, the fallback; NumPy/OpenCV in float32."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np

from dpm4d_torch.geometry.camera import CameraRig, PinholeCamera, cad60_perspective, camera_from_dict


@dataclass(frozen=True)
class MSERSettings:
    """Settings of :func:`dpm4d_torch.segmentation.mser.foreground_mask` (see that module's
    docstring for each step).

    Depths and lengths in mm, areas of the person in m², MSER areas as fractions of the image.
    """

    near: float = 300.0
    far: float = 8000.0
    delta: int = 4
    min_area: float = 0.002
    max_area: float = 0.5
    max_variation: float = 0.5
    median: bool = True
    remove_floor: bool = True
    floor_tol: float = 50.0
    floor_max_tilt_deg: float = 50.0
    floor_min_fraction: float = 0.03
    floor_max_below: float = 0.01
    ransac_iterations: int = 64
    ransac_points: int = 2000
    seed: int = 0
    min_person_area_m2: float = 0.08
    max_person_area_m2: float = 2.5
    min_person_height: float = 450.0
    max_person_height: float = 2400.0
    max_person_width: float = 2200.0
    max_depth_spread: float = 1200.0
    max_depth_jump: float = 150.0
    max_fill_ratio: float = 0.75
    reject_corner_regions: bool = True
    fill_holes: bool = True
    max_pixels: int = 120000
    max_levels: int = 4
    cut_regions: bool = True
    fallback: bool = True
    fallback_min_person_height: float = 250.0
    attach_near_fragments: bool = True
    near_fragment_min_area_m2: float = 0.003

    def __post_init__(self) -> None:
        for k in ("near", "far", "floor_tol", "min_person_area_m2", "max_person_area_m2", "min_person_height",
                  "fallback_min_person_height", "near_fragment_min_area_m2", "max_person_height", "max_person_width", "max_depth_spread", "max_variation"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{k}: expected a positive number, got {v!r}")
        if isinstance(self.max_depth_jump, bool) or not isinstance(self.max_depth_jump, (int, float)) or not (
            math.isfinite(self.max_depth_jump) and self.max_depth_jump >= 0
        ):
            raise ValueError(f"max_depth_jump: expected a non-negative number (mm; 0 = no split), got {self.max_depth_jump!r}")
        if self.far <= self.near:
            raise ValueError(f"far: must exceed near ({self.near}), got {self.far}")
        for k in ("min_area", "max_area", "floor_min_fraction", "floor_max_below", "max_fill_ratio"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= 1:
                raise ValueError(f"{k}: expected a fraction in [0, 1], got {v!r}")
        if self.min_area >= self.max_area:
            raise ValueError(f"min_area: must be below max_area ({self.max_area}), got {self.min_area}")
        for k in ("delta", "ransac_iterations", "ransac_points", "max_pixels", "max_levels"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{k}: expected a positive int, got {v!r}")
        for k in ("cut_regions", "fallback", "attach_near_fragments"):
            if not isinstance(getattr(self, k), bool):
                raise ValueError(f"{k}: expected true or false, got {getattr(self, k)!r}")
        if not 0 < self.floor_max_tilt_deg < 90:
            raise ValueError(f"floor_max_tilt_deg: expected (0, 90) degrees, got {self.floor_max_tilt_deg!r}")


def _as_camera(camera: Any, height: int, width: int) -> PinholeCamera:
    """The camera for an ``height x width`` depth image (default: CAD-60's, resized)."""
    if camera is None:
        camera = cad60_perspective()
    elif isinstance(camera, CameraRig):
        camera = camera.depth
    elif isinstance(camera, dict):
        camera = camera_from_dict(camera, "camera")
    if not isinstance(camera, PinholeCamera):
        raise ValueError(f"camera: expected a PinholeCamera (the depth camera), got {type(camera).__name__}")
    if (camera.width, camera.height) != (width, height):
        camera = camera.resized(width, height)
    return camera


def to_gray8(depth: np.ndarray, near: float, far: float, invalid: np.ndarray | None = None) -> np.ndarray:
    """Step 3's mapping: ``(H, W)`` mm → uint8, ``round(254 (clip(z) - near) / (far - near))``, holes 255."""
    a = 254.0 / (far - near)
    g = cv2.convertScaleAbs(depth.astype(np.float32, copy=False), alpha=a, beta=-near * a)  # rounds, saturates
    np.minimum(g, 254, out=g)
    g[depth < near] = 0
    bad = depth <= 0
    if invalid is not None:
        bad |= invalid
    g[bad] = 255
    return g


def _floor_pixels(depth: np.ndarray, cam: PinholeCamera, s: MSERSettings) -> np.ndarray | None:
    """Step 2: bool (H, W) floor pixels, or None when no floor is found."""
    h, w = depth.shape
    flat = depth.ravel()
    valid_idx = np.flatnonzero(flat > 0)
    n_valid = len(valid_idx)
    if n_valid < 50:
        return None
    rng = np.random.default_rng(s.seed)
    lower = valid_idx[valid_idx >= (h // 2) * w]
    if len(lower) < 3:
        return None
    rx = ((np.arange(w) - cam.cx) / cam.fx).astype(depth.dtype)
    ry = ((np.arange(h) - cam.cy) / cam.fy).astype(depth.dtype)

    def points(idx: np.ndarray) -> np.ndarray:
        z = flat[idx]
        return np.stack([rx[idx % w] * z, ry[idx // w] * z, z], -1)

    sub = points(valid_idx[rng.integers(0, n_valid, size=min(s.ransac_points, n_valid))])
    # triplets: a random valid pixel of the lower half and two valid pixels within
    # +-max(H, W) / 8 of it (local triplets mostly lie on one surface; a floor that fills
    # only the bottom rows is still sampled often)
    k_it = s.ransac_iterations
    first = lower[rng.integers(0, len(lower), size=k_it)]
    r = max(h, w) // 8
    du = rng.integers(-r, r + 1, size=(k_it, 2))
    dv = rng.integers(-r, r + 1, size=(k_it, 2))
    u2 = np.clip((first % w)[:, None] + du, 0, w - 1)
    v2 = np.clip((first // w)[:, None] + dv, 0, h - 1)
    others = v2 * w + u2
    good = (flat[others] > 0).all(1) & (others != first[:, None]).all(1) & (others[:, 0] != others[:, 1])
    if not good.any():
        return None
    tri = points(np.concatenate([first[good, None], others[good]], 1))  # (K, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    n = n[ok] / norm[ok, None]
    p0 = tri[ok, 0]
    n = np.where(n[:, 1:2] > 0, -n, n)  # orient up (-y)
    cos_tilt = math.cos(math.radians(s.floor_max_tilt_deg))
    up_ok = -n[:, 1] >= cos_tilt
    n, p0 = n[up_ok], p0[up_ok]
    if len(n) == 0:
        return None
    c = (n * p0).sum(1)
    height = sub @ n.T - c[None, :]  # (M, K) signed height above each plane
    inl = (np.abs(height) < s.floor_tol).sum(0)
    below = (height < -3 * s.floor_tol).mean(0)
    score = np.where(below <= s.floor_max_below, inl, -1)
    best = int(np.argmax(score))
    if score[best] < s.floor_min_fraction * len(sub):
        return None
    nb, cb = n[best], c[best]
    # least-squares refit on the subsample's inliers
    inliers = sub[np.abs(height[:, best]) < s.floor_tol]
    if len(inliers) >= 3:
        m = inliers.mean(0)
        _, _, vt = np.linalg.svd(inliers - m, full_matrices=False)
        nn = vt[2] if vt[2, 1] < 0 else -vt[2]
        if -nn[1] >= cos_tilt:
            nb, cb = nn, float(nn @ m)
    # height of every pixel's point: z * (n . ray(u, v)) - c
    nb = nb.astype(depth.dtype)
    hh = depth * (nb[0] * rx[None, :] + nb[1] * ry[:, None] + nb[2]) - depth.dtype.type(cb)
    return (depth > 0) & (hh < s.floor_tol)


def _mask_one(depth: np.ndarray, cam: PinholeCamera, s: MSERSettings) -> tuple[np.ndarray, list]:
    """Steps 2-8 at the working resolution: bool (H, W) and the kept regions' depth ranges."""
    h, w = depth.shape
    floor = _floor_pixels(depth, cam, s) if s.remove_floor else None
    g = to_gray8(depth, s.near, s.far, floor)
    if s.median:  # not kornia.filters.median_blur: it pads with zeros where OpenCV replicates the border
        g = cv2.medianBlur(g, 3)
    n_pix = h * w
    mser = cv2.MSER_create(delta=s.delta, min_area=max(1, int(s.min_area * n_pix)),
                           max_area=max(2, int(s.max_area * n_pix)), max_variation=float(s.max_variation))
    regions, boxes = mser.detectRegions(g)
    regions, boxes = list(regions), list(boxes)
    lo_a, hi_a = max(1, int(s.min_area * n_pix)), int(s.max_area * n_pix)
    # Extra extremal regions at chosen thresholds, scored by eq. 5 like the others. OpenCV
    # scores a region by its growth since level L - delta, and only at levels where it grows:
    # a region that forms quickly (noisy depth inside a person) and then stays constant up to
    # a large merge (the wall behind, or the hole level 255) is never reported. The
    # thresholds: the hole level (components of g < 255) and the valleys of the histogram of
    # grey levels (depth layers separated by empty space).
    fxfy = cam.fx * cam.fy
    step = (s.far - s.near) / 254.0
    jump = _far_side_of_jumps(depth, s.max_depth_jump) if s.max_depth_jump > 0 else None
    cut = (jump | (depth <= 0)) if jump is not None else None
    # cut_regions: the same thresholds once more with the far sides of depth jumps removed. A
    # person standing behind a counter joins it in every component of g <= L, and where the
    # counter fills half the frame that component exceeds T (eq. 6) and is never split
    # (step 5b); cut at the jump, the person is a region of its own. Such a region's eq. 5
    # growth is measured in the cut image too (``blocked`` below).
    use_cut = s.cut_regions and cut is not None and bool(cut.any())
    extra: list[tuple[np.ndarray, tuple[int, int, int, int], np.ndarray | None]] = []

    def components(binary: np.ndarray, blocked: np.ndarray | None, plain=None) -> tuple:
        n_cc, lab, stats, _ = cv2.connectedComponentsWithStats(binary.view(np.uint8), connectivity=4)
        for i in np.nonzero((stats[:, 4] >= lo_a) & (stats[:, 4] <= hi_a))[0]:
            if i == 0:
                continue  # label 0: pixels above the threshold
            x0, y0, bw, bh = (int(v) for v in stats[i, :4])
            yy, xx = np.nonzero(lab[y0:y0 + bh, x0:x0 + bw] == i)
            if plain is not None:  # only where the uncut component was too large to be judged (> T)
                p_lab, p_stats = plain
                if p_stats[p_lab[yy[0] + y0, xx[0] + x0], 4] <= hi_a:
                    continue
            extra.append((np.stack([xx + x0, yy + y0], 1).astype(np.int32), (x0, y0, bw, bh), blocked))
        return lab, stats

    for level in _valley_levels(g, s.delta, s.max_levels):
        below = g <= level
        lab, stats = components(below, None)
        if use_cut and bool((stats[1:, 4] > hi_a).any()):  # nothing too large: nothing to cut out
            components(below & ~cut, cut, (lab, stats))
    sources = [(pts, box, None) for pts, box in zip(regions, boxes)] + extra
    ff_mask = np.zeros((h + 2, w + 2), np.uint8)
    seen: set[tuple[int, int, int, bool]] = set()

    # "touching" a border: within 2.5 % of the image size (registered Kinect frames have
    # bands without readings along their edges)
    mx, my = int(0.025 * w), int(0.025 * h)

    # eq. 5 for every dark extremal region first (flood fills are cheap), then the person
    # rule in order of stability: a region already wholly inside the mask (a nested,
    # less stable one) is not judged again
    regs = []
    for pts, box, blocked in sources:
        xs, ys = pts[:, 0], pts[:, 1]
        vals = g[ys, xs]
        level = int(vals.max())
        if level >= 255 - s.delta or len(pts) < lo_a:
            continue
        k = int(np.argmin(vals))
        key = (int(xs[k]), int(ys[k]), level, blocked is not None)
        if key in seen:
            continue
        seen.add(key)
        # dark extremal region check and eq. 5, by flood fill from the region's darkest pixel
        area = len(pts)
        a_l = _flood_area(g, ff_mask, key[:2], int(vals[k]), level, blocked)
        if abs(a_l - area) > 0.02 * area + 2:
            continue  # not the component of g <= L: a bright (inverted-pass) region
        a_d = _flood_area(g, ff_mask, key[:2], int(vals[k]), min(level + s.delta, 254), blocked)
        regs.append(((a_d - area) / area, -area, pts, box, blocked is not None))
    regs.sort(key=lambda r: (r[0], r[1]))

    def judge(s: MSERSettings) -> tuple[np.ndarray, list]:
        """Steps 5-7 on the regions above with the person rule of ``s``."""

        def person_like(pts: np.ndarray, box: tuple[int, int, int, int]):
            """The person rule on one part: ``None`` or its (lo, hi) depth range (mm)."""
            bx, by, bw, bh = box
            hist = np.bincount(g[pts[:, 1], pts[:, 0]], minlength=256)[:255]
            n_ok = int(hist.sum())
            if n_ok < 0.5 * len(pts):
                return None
            cdf = np.cumsum(hist)
            q5, q50, q95 = (int(np.searchsorted(cdf, q * n_ok)) for q in (0.05, 0.5, 0.95))
            zmed = s.near + q50 * step
            if not s.min_person_area_m2 * 1e6 <= len(pts) * zmed * zmed / fxfy <= s.max_person_area_m2 * 1e6:
                return None
            if not s.min_person_height <= bh * zmed / cam.fy <= s.max_person_height:
                return None
            if bw * zmed / cam.fx > s.max_person_width:
                return None
            if s.reject_corner_regions and (bx <= mx or bx + bw >= w - mx) and (by <= my or by + bh >= h - my):
                return None  # touches two adjacent image borders: a wall/corner piece, not a person
            if len(pts) > s.max_fill_ratio * bw * bh or _opened_fill(pts, box) > s.max_fill_ratio:
                return None  # fills its bounding box like a box, cabinet or wall strip
            if (q95 - q5) * step > s.max_depth_spread:
                return None
            nz = np.flatnonzero(hist)
            return s.near + nz[0] * step, s.near + nz[-1] * step

        mask = np.zeros((h, w), dtype=bool)
        parents = np.zeros((h, w), dtype=bool)
        ranges = []
        for _, _, pts, box, was_cut in regs:
            xs, ys = pts[:, 0], pts[:, 1]
            if mask[ys, xs].all():
                continue
            split = jump is not None and bool(jump[ys, xs].any())
            if split:
                kept = _split_and_judge(pts, box, cut, g, s, step, fxfy, lo_a, person_like)
            else:
                rng_ = person_like(pts, tuple(int(v) for v in box))
                kept = [] if rng_ is None else [(pts, rng_)]
            if s.cut_regions and (was_cut or split):  # a part cut out at jumps may be the wall between the legs
                kept = [(p, r) for p, r in kept if not _seen_through_a_gap(p, depth, s.max_depth_jump)]
            for part, (lo, hi) in sorted(kept, key=lambda kp: -len(kp[0])):
                if mask[part[:, 1], part[:, 0]].any():
                    continue
                mask[part[:, 1], part[:, 0]] = True
                parents[ys, xs] = True
                ranges.append((lo, hi))
        if cut is not None and ranges:
            # give back the cut pixels of the kept regions next to the mask: holes the median
            # filled, and far-side pixels at the person's own depth (the person behind an edge)
            ok = depth <= 0
            for lo, hi in ranges:
                ok |= (depth >= lo - s.max_depth_jump) & (depth <= hi + s.max_depth_jump)
            zone = parents & cut & ok & ~mask
            kernel = np.ones((3, 3), np.uint8)
            for _ in range(2):
                grow = cv2.dilate(mask.view(np.uint8), kernel).view(bool) & zone
                if not grow.any():
                    break
                mask |= grow
                zone &= ~grow
        if s.attach_near_fragments and ranges:
            ranges = ranges + _attach_near_fragments(mask, depth, floor, ranges, s, fxfy)
        if s.fill_holes and mask.any():
            mask = _fill_holes(mask, depth <= 0)
        return mask, ranges

    mask, ranges = judge(s)
    if s.fallback and not ranges:
        # step 8: nothing passed the person rule. Judge the same regions again with the two
        # rules that lose truncated and occluded people relaxed: a region touching two
        # adjacent borders (a close person cut by the frame, a person seated at its edge) and
        # the height limit (the head and shoulders above a counter)
        mask, ranges = judge(replace(
            s, reject_corner_regions=False, min_person_height=min(s.min_person_height, s.fallback_min_person_height)))
    return mask, ranges


def _seen_through_a_gap(pts: np.ndarray, depth: np.ndarray, jump: float) -> bool:
    """Whether a part ``(N, 2)`` cut out at depth jumps is background seen between nearer
    things (the wall between a person's legs): most of the pixels just outside it (holes
    counted as far) are nearer than its median by more than ``jump`` mm. A person behind a
    counter has the counter nearer along one side only, the wall farther along the others."""
    h, w = depth.shape
    (bx, by), (ex, ey) = pts.min(0), pts.max(0)
    x0, y0, x1, y1 = max(0, int(bx) - 5), max(0, int(by) - 5), min(w, int(ex) + 6), min(h, int(ey) + 6)
    local = np.zeros((y1 - y0, x1 - x0), np.uint8)
    local[pts[:, 1] - y0, pts[:, 0] - x0] = 1
    # the ring 3-4 pixels out: beyond the cut band (far sides within 2 pixels of a jump)
    ring = (cv2.dilate(local, np.ones((9, 9), np.uint8)) > 0) & (cv2.dilate(local, np.ones((5, 5), np.uint8)) == 0)
    d = depth[y0:y1, x0:x1]
    around = d[ring]  # holes count as far: no reading is not an occluder
    if around.size == 0:
        return False
    inside = depth[pts[:, 1], pts[:, 0]]
    inside = inside[inside > 0]
    if inside.size == 0:
        return False
    return float(((around > 0) & (around < float(np.median(inside)) - jump)).mean()) > 0.5


def _attach_near_fragments(mask: np.ndarray, depth: np.ndarray, floor: np.ndarray | None, ranges: list,
                           s: "MSERSettings", fxfy: float) -> list:
    """Step 6b, in place on ``mask``: small pieces nearer than every kept part, within 3 pixels
    of the mask, join it (a hand or forearm reaching towards the camera: beyond the depth
    jump from the torso it is a region of its own, too small for the person rule, and the
    cut band and the edge's missing readings keep it from touching the torso's part). A piece
    joins with a metric area from ``near_fragment_min_area_m2`` (the mixed pixels between an
    occluder's edge and the legs behind it are smaller) to below ``min_person_area_m2`` (an
    occluder before the person is larger). Returns the depth ranges ``[(lo, hi)]`` of the
    pieces joined."""
    lo_all = min(lo for lo, _ in ranges)
    cand = (depth > 0) & ~mask & (depth < lo_all)
    if floor is not None:
        cand &= ~floor
    if not cand.any():
        return []
    n, lab, stats, _ = cv2.connectedComponentsWithStats(cand.view(np.uint8), connectivity=4)
    near = cv2.dilate(mask.view(np.uint8), np.ones((7, 7), np.uint8)).view(bool)
    touching = np.unique(lab[near & cand])
    out = []
    for i in touching[touching > 0].tolist():
        x0, y0, bw, bh = (int(v) for v in stats[i, :4])
        piece = lab[y0:y0 + bh, x0:x0 + bw] == i
        z = depth[y0:y0 + bh, x0:x0 + bw][piece]
        zmed = float(np.median(z))
        area = int(stats[i, 4]) * zmed * zmed / fxfy
        if not s.near_fragment_min_area_m2 * 1e6 <= area < s.min_person_area_m2 * 1e6:
            continue  # the mixed pixels along an occluder's edge are smaller than a hand
        mask[y0:y0 + bh, x0:x0 + bw] |= piece
        out.append((float(z.min()), float(z.max())))
    return out


def _opened_fill(pts: np.ndarray, box) -> float:
    """Fill ratio (area / bounding box) of a part after a 5x5 opening: thin appendages (a
    box's visible top edge, a one-pixel bridge) do not make a box look person-like."""
    bx, by, bw, bh = (int(v) for v in box)
    local = np.zeros((bh, bw), np.uint8)
    local[pts[:, 1] - by, pts[:, 0] - bx] = 1
    opened = cv2.morphologyEx(local, cv2.MORPH_OPEN, np.ones((5, 5), np.uint8))
    rows, cols = np.flatnonzero(opened.any(1)), np.flatnonzero(opened.any(0))
    if len(rows) == 0:
        return 0.0
    return float(opened.sum()) / float((rows[-1] - rows[0] + 1) * (cols[-1] - cols[0] + 1))


def _far_side_of_jumps(depth: np.ndarray, jump: float) -> np.ndarray:
    """Bool (H, W) jump pixels: those with a reading nearer by more than ``jump`` mm at 1 or 2
    pixels along their row or column (2 bridges the one-pixel holes Kinect leaves at edges).
    One min filter over a radius-2 cross, holes counted as infinitely far."""
    d = depth.astype(np.float32, copy=False)
    far = np.where(d > 0, d, np.float32(np.inf))
    kernel = np.zeros((5, 5), np.uint8)
    kernel[2, :] = 1
    kernel[:, 2] = 1
    nearest = cv2.erode(far, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=float("inf"))
    return (d > 0) & (d - nearest > jump)


def _split_and_judge(pts: np.ndarray, box, cut: np.ndarray, g: np.ndarray, s: "MSERSettings", step: float,
                     fxfy: float, min_area: int, person_like) -> list:
    """Step 5b: split a region at its cut pixels and judge the parts.

    The parts are the 4-connected components of the region minus ``cut``. Parts of at least
    ``min_area`` pixels are judged by ``person_like``; the others, and failed parts whose
    metric area is below ``min_person_area_m2`` (too small to be a person or an object of
    their own: the person's pieces cut off by self-occlusion, an arm in front of the torso),
    join the kept part they touch within 2 pixels. An occluding box is larger and fails the
    rule itself, so it is not merged. Returns ``[(pts, (lo, hi)), ...]`` of the kept parts.
    """
    bx, by, bw, bh = (int(v) for v in box)
    local = np.zeros((bh, bw), np.uint8)
    local[pts[:, 1] - by, pts[:, 0] - bx] = 1
    local[cut[by:by + bh, bx:bx + bw]] = 0
    n, lab, stats, _ = cv2.connectedComponentsWithStats(local, connectivity=4)
    if n <= 1:
        return []
    kept_labels, ranges = [], []
    for i in np.flatnonzero(stats[:, 4] >= min_area):
        if i == 0:
            continue
        x0, y0, pw, ph = (int(v) for v in stats[i, :4])
        yy, xx = np.nonzero(lab[y0:y0 + ph, x0:x0 + pw] == i)
        part = np.stack([xx + x0 + bx, yy + y0 + by], 1).astype(np.int32)
        r = person_like(part, (x0 + bx, y0 + by, pw, ph))
        if r is not None:
            kept_labels.append(int(i))
            ranges.append(r)
    if not kept_labels:
        return []
    # fragments: the small (metric area) parts, by their mean grey level
    gl = g[by:by + bh, bx:bx + bw].astype(np.float64)
    area = stats[:, 4].astype(np.float64)
    mean_level = np.bincount(lab.ravel(), weights=gl.ravel(), minlength=n) / np.maximum(area, 1)
    z = s.near + mean_level * step
    small = area * z * z / fxfy < s.min_person_area_m2 * 1e6
    small[0] = False
    owner = np.zeros(n, np.int64)  # 0: none, k + 1: kept part k
    kl = np.zeros((bh, bw), np.uint8)
    for k, i in enumerate(kept_labels[:254]):
        kl[lab == i] = k + 1
        owner[i] = k + 1
    if small.any():
        kd = cv2.dilate(kl, np.ones((5, 5), np.uint8))
        on = kd > 0
        touch = np.zeros(n, np.int64)
        np.maximum.at(touch, lab[on], kd[on].astype(np.int64))
        merge = small & (owner == 0) & (touch > 0)
        owner[merge] = touch[merge]
    olab = owner[lab]
    out = []
    for k in range(len(kept_labels[:254])):
        yy, xx = np.nonzero(olab == k + 1)
        out.append((np.stack([xx + bx, yy + by], 1).astype(np.int32), ranges[k]))
    return out


def _valley_levels(g: np.ndarray, delta: int, max_levels: int) -> list[int]:
    """Thresholds for extra extremal regions: 254 (just below the hole level) and up to
    ``max_levels`` valleys of the grey-level histogram (box-smoothed over ``2 delta + 1``
    levels; a valley is a level whose smoothed count is the minimum over ``± delta`` and at
    most a quarter of the smaller of the highest peaks on either side), lowest counts first;
    each valley is thresholded at the far end of its flat bottom (the whole nearer layer)."""
    hist = np.bincount(g.ravel(), minlength=256)[:255].astype(np.float64)
    nz = np.flatnonzero(hist)
    if len(nz) == 0:
        return []
    lo, hi = int(nz[0]), int(nz[-1])
    k = 2 * delta + 1
    sm = np.convolve(hist, np.ones(k) / k, mode="same")[lo:hi + 1]
    n = len(sm)
    if n <= 2 * delta:
        return [254]
    pad = np.pad(sm, delta, mode="edge")
    local_min = np.lib.stride_tricks.sliding_window_view(pad, k).min(1)
    left = np.maximum.accumulate(sm)
    right = np.maximum.accumulate(sm[::-1])[::-1]
    idx = np.arange(n)
    ok = (sm <= local_min) & (idx >= delta) & (idx < n - delta) & (sm <= 0.25 * np.minimum(left, right))
    cand = np.flatnonzero(ok)
    levels: list[int] = []
    taken: list[int] = []
    for c in cand[np.argsort(sm[cand], kind="stable")]:
        if all(abs(int(c) - t) > delta for t in taken):
            taken.append(int(c))
            end = int(c)
            while end + 1 < n and sm[end + 1] <= sm[c]:
                end += 1
            levels.append(lo + end)
            if len(levels) >= max_levels:
                break
    return sorted(set(levels)) + [254]


def _flood_area(g: np.ndarray, ff_mask: np.ndarray, seed: tuple[int, int], sv: int, level: int,
                blocked: np.ndarray | None = None) -> int:
    """Pixel count of the 4-connected component of ``g <= level`` containing ``seed``, not
    entering the ``blocked`` pixels (bool (H, W)) where given."""
    ff_mask[:] = 0
    if blocked is not None:
        ff_mask[1:-1, 1:-1][blocked] = 1
    flags = 4 | cv2.FLOODFILL_FIXED_RANGE | cv2.FLOODFILL_MASK_ONLY | (1 << 8)
    area, _, _, _ = cv2.floodFill(g, ff_mask, seed, 0, loDiff=sv, upDiff=max(0, level - sv), flags=flags)
    return int(area)


def _fill_holes(mask: np.ndarray, hole: np.ndarray) -> np.ndarray:
    """Fill background components enclosed by ``mask`` that are mostly no-reading pixels.

    Works in the mask's bounding box grown by one pixel: there, a non-mask component touching
    the box's edge connects to the outside (or is at the image border), so the enclosed
    components are exactly those not touching it.
    """
    ys, xs = np.nonzero(mask.any(1))[0], np.nonzero(mask.any(0))[0]
    H, W = mask.shape
    y0, y1 = max(0, int(ys[0]) - 1), min(H, int(ys[-1]) + 2)
    x0, x1 = max(0, int(xs[0]) - 1), min(W, int(xs[-1]) + 2)
    m = mask[y0:y1, x0:x1]
    n, lab, stats, _ = cv2.connectedComponentsWithStats((~m).view(np.uint8), connectivity=4)
    if n <= 1:
        return mask
    h, w = m.shape
    x, y, bw, bh = stats[:, 0], stats[:, 1], stats[:, 2], stats[:, 3]
    border = (x == 0) | (y == 0) | (x + bw == w) | (y + bh == h)
    n_hole = np.bincount(lab.ravel(), weights=hole[y0:y1, x0:x1].ravel(), minlength=n)
    fill = (~border) & (n_hole >= 0.5 * stats[:, 4])
    fill[0] = False  # label 0 is the mask itself
    if not fill.any():
        return mask
    out = mask.copy()
    out[y0:y1, x0:x1] |= fill[lab]
    return out


def _segment_frame(depth: np.ndarray, cam: PinholeCamera, s: MSERSettings) -> np.ndarray:
    h, w = depth.shape
    k = max(1, math.ceil(math.sqrt(h * w / s.max_pixels)))
    if k == 1:
        return _mask_one(depth, cam, s)[0]
    small = np.ascontiguousarray(depth[::k, ::k])
    hs, ws = small.shape
    cam_s = PinholeCamera(cam.fx / k, cam.fy / k, cam.cx / k, cam.cy / k, ws, hs)
    m, ranges = _mask_one(small, cam_s, s)
    up = cv2.resize(m.astype(np.uint8), (ws * k, hs * k), interpolation=cv2.INTER_NEAREST)[:h, :w].astype(bool)
    if up.shape != (h, w):
        full = np.zeros((h, w), dtype=bool)
        full[: up.shape[0], : up.shape[1]] = up
        up = full
    if ranges:
        margin = 2 * s.delta * (s.far - s.near) / 254.0
        ok = depth <= 0
        for lo, hi in ranges:
            ok |= (depth >= lo - margin) & (depth <= hi + margin)
        up &= ok
    return up
