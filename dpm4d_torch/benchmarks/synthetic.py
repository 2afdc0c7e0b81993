"""Benchmark of the synthetic RGB-D generator: ``python -m dpm4d_torch.bench synthetic``.

Prints medians over repeats (``benchmarks._timing.median_seconds``) of

* polisphere depth rendering of one 320x240 frame (the default body, ~84 spheres), with the
  brute-force yardstick measured in the same run: every sphere ray-cast at every pixel;
* ``generate_video`` per frame (room once per video, person, Kinect model; no files);
* ``generate_dataset`` per frame, PNG writing through ``CAD60Writer`` included — the
  figure the issue's target (>= 20 frames per second at 320x240) is about.

Options: ``--repeats R`` (default 5), ``--frames N`` per video (default 25), ``--threads T``
(torch threads for the rendering lines; the generator always runs single-threaded).
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import torch

from dpm4d_torch.benchmarks._timing import median_seconds
from dpm4d_torch.data import synthetic as sy
from dpm4d_torch.kinematics import polisphere as ps


def _brute_depth(centres: torch.Tensor, radii: torch.Tensor, cam, H: int, W: int) -> torch.Tensor:
    """Every sphere against every pixel (the yardstick): ``(B, 1, H, W)``."""
    v, u = torch.meshgrid(torch.arange(H, dtype=centres.dtype), torch.arange(W, dtype=centres.dtype), indexing="ij")
    d = torch.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, torch.ones_like(u)], -1).view(1, 1, H * W, 3)
    c = centres.unsqueeze(2)  # (B, S, 1, 3)
    d2 = (d * d).sum(-1)
    s = (d * c).sum(-1) / d2
    e = c - s.unsqueeze(-1) * d
    disc = radii.unsqueeze(-1) ** 2 - (e * e).sum(-1)
    t = torch.where(disc >= 0, s - torch.sqrt(disc.clamp_min(0) / d2), torch.full_like(s, float("inf")))
    z = t.amin(1)
    return torch.where(torch.isfinite(z), z, torch.zeros_like(z)).view(-1, 1, H, W)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dpm4d_torch.bench synthetic")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--frames", type=int, default=25)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)

    old = torch.get_num_threads()
    torch.set_num_threads(a.threads)
    try:
        cfg = sy.load_generator_config()
        subj = sy.make_subject(1, 0, cfg)
        rig = sy.make_rig(False, cfg)
        m = sy.activity_motion("waving", subj.body, 1, 15.0, sy._gen(0), cfg)
        _, _, c, r, _ = sy._pose_in_room(subj, m, 0.0, 2800.0)
        room = sy.make_room(sy._gen(1), cfg, 0.0, 2800.0, aim_height=0.5 * subj.height)
        cam = rig.rgb
        c = sy._transform(room.cam_from_room(), c).float()
        r = r.float()
        H, W = cam.height, cam.width
        S = c.shape[1]
        ref = _brute_depth(c, r, cam, H, W)
        fast = ps.render_depth(c, r, cam, H, W)
        agree = float((ref - fast).abs().max())
        t_fast = median_seconds(lambda: ps.render_depth(c, r, cam, H, W), a.repeats)
        t_full = median_seconds(lambda: ps.render(c, r, subj.spec.part_id, cam, H, W), a.repeats)
        t_brute = median_seconds(lambda: _brute_depth(c, r, cam, H, W), a.repeats)
        print(f"polisphere render_depth 1x{W}x{H}, {S} spheres, float32, {a.threads} thread(s): "
              f"{t_fast * 1e3:.2f} ms (brute force every sphere x every pixel: {t_brute * 1e3:.2f} ms, "
              f"x{t_brute / t_fast:.1f}; max |diff| {agree:.3g} mm)")
        print(f"polisphere render (depth, part, normals, points): {t_full * 1e3:.2f} ms")
    finally:
        torch.set_num_threads(old)

    g = lambda: sy._gen(0, "bench")  # noqa: E731
    t_vid = median_seconds(lambda: sy.generate_video(subj, "waving", a.frames, g(), rig, cfg), a.repeats)
    print(f"generate_video ({a.frames} frames, no files): {t_vid / a.frames * 1e3:.1f} ms/frame = "
          f"{a.frames / t_vid:.1f} frames/s")
    tmp = Path(tempfile.mkdtemp(prefix="dpm4d-bench-synthetic-"))
    try:
        k = [0]

        def write() -> None:
            k[0] += 1
            sy.generate_dataset(tmp / f"d{k[0]}", subjects=1, videos=1, frames=a.frames, seed=0, config=cfg)

        t_ds = median_seconds(write, a.repeats)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"generate_dataset (1 subject x 1 video x {a.frames} frames, PNGs via CAD60Writer): "
          f"{t_ds / a.frames * 1e3:.1f} ms/frame = {a.frames / t_ds:.1f} frames/s (target >= 20)")
    return 0
