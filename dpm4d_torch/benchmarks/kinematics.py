"""Kinematics benchmark: ``python -m dpm4d_torch.bench kinematics [--frames N] [--repeats R] [--scene N] [--threads T] [--temporal V]``.

1. Closed-form IK (eqs. 9-16) of all four limbs of ``N`` frames (``4 N`` limbs, one batched
   call with per-limb DH tables), float32 and float64, median seconds over repeats; next to
   it, in the same run, batched FK of the same limbs as the baseline (ratio IK / FK).
3. The same on the synthetic generator's videos (``--videos``): Kinect noise, room, the
   subject's own link lengths vs. the default body scaled per frame by the torso.
4. With and without the temporal smoothing of the elbow/knee choice over a video
   (``--temporal`` videos of ``--temporal-frames``): whole video per call and in calls of 4.
2. The lifting step on a synthetic scene (:func:`synthetic_scene`: the body model posed at
   random, rendered as polispheres): elbow and knee 3-D error (median, 75th and 90th
   percentile, mm) from the true 2-D shoulders, hands, hips, feet and the rendered depth,
   and the time per frame (median of warm calls; the process's first call, which imports
   ``pytorch_kinematics`` and builds the body's chains, apart).
"""

from __future__ import annotations

import argparse
import sys
from typing import NamedTuple

import torch

from dpm4d_torch.benchmarks._timing import DEVICE_HELP, bench_device, median_seconds, synchronized
from dpm4d_torch.data import synthetic as sy
from dpm4d_torch.geometry.camera import cad60_perspective
from dpm4d_torch.kinematics.body import axis_angle_matrix, load_body
from dpm4d_torch.kinematics.dh import _forward_kinematics, forward_kinematics
from dpm4d_torch.kinematics.ik import _inverse_kinematics, inverse_kinematics
from dpm4d_torch.kinematics.lifting import (
    _default_spec,
    KinematicLifter,
    lift_pose,
    LiftingSettings,
    load_lifting_settings,
)
from dpm4d_torch.kinematics.polisphere import body_spheres, render_depth

__all__ = ["Scene", "synthetic_scene", "main"]


class Scene(NamedTuple):
    """A rendered test scene: ``joints_3d (B, 15, 3)`` mm, ``joints_2d (B, 15, 2)`` px,
    ``depth (B, 1, H, W)`` mm, ``q (B, 4, 6)``, ``swivel (B, 4)``, ``root (B, 4, 4)``,
    the ``camera``, the ``body`` and the polisphere ``spec``."""

    joints_3d: torch.Tensor
    joints_2d: torch.Tensor
    depth: torch.Tensor
    q: torch.Tensor
    swivel: torch.Tensor
    root: torch.Tensor
    camera: object
    body: object
    spec: object


def synthetic_scene(frames: int = 16, seed: int = 0, dtype: torch.dtype = torch.float64, yaw: float = 0.6) -> Scene:
    """The default body in random natural poses 3.3 m in front of CAD-60's camera, rendered.

    Torso turned about the vertical by up to ``±yaw`` rad; limb angles and swivels uniform in
    the body's natural ranges; depth = exact ray-cast of its polisphere body
    (:func:`dpm4d_torch.kinematics.polisphere.render_depth`), 320 x 240.
    """
    body = load_body("default")
    cam = cad60_perspective()
    spec = _default_spec(body)
    g = torch.Generator().manual_seed(seed)
    q = body.sample_q(frames, g)
    sw = body.sample_swivel(frames, g)
    root = torch.eye(4, dtype=torch.float64).repeat(frames, 1, 1)
    ang = (torch.rand(frames, generator=g, dtype=torch.float64) * 2 - 1) * yaw
    up = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64).expand(frames, 3)
    root[:, :3, :3] = axis_angle_matrix(up, ang)
    root[:, :3, 3] = torch.tensor([0.0, -150.0, 3300.0], dtype=torch.float64)
    J = body.pose(root, q, swivel=sw)
    c, r, _ = body_spheres(J, spec)
    D = render_depth(c, r, cam, cam.height, cam.width)
    j2 = cam.project(J)
    return Scene(J.to(dtype), j2.to(dtype), D.to(dtype), q.to(dtype), sw.to(dtype), root.to(dtype), cam, body, spec)


def _ik_inputs(frames: int, dtype: torch.dtype):
    body = load_body("default")
    g = torch.Generator().manual_seed(0)
    q = body.sample_q(frames, g).reshape(frames * 4, 6).to(dtype)
    dh = body.dh_tables(dtype).repeat(frames, 1, 1)  # (4 N, 6, 4): limb tables per item
    T = forward_kinematics(dh, q)[:, 6]
    return dh, q, T


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dpm4d_torch.bench kinematics")
    ap.add_argument("--frames", type=int, default=1000, help="frames for the IK timing (4 limbs each)")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--scene", type=int, default=24, help="frames of the lifting scene (0: skip)")
    ap.add_argument("--videos", type=int, default=4, help="synthetic-generator videos for the lifting check (0: skip)")
    ap.add_argument("--temporal", type=int, default=16,
                    help="synthetic-generator videos for the with/without temporal smoothing check (0: skip)")
    ap.add_argument("--temporal-frames", type=int, default=20, help="frames per video of that check")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch intra-op threads (default 1: on the shared 2-core machine two threads "
                         "mostly measure contention; 0 leaves torch's default)")
    ap.add_argument("--device", default="cpu", help=DEVICE_HELP + " (the IK timing and the lifting scene; the "
                    "generator and temporal checks run on the CPU)")
    args = ap.parse_args(argv)
    try:
        device = bench_device(args.device)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.threads > 0:
        torch.set_num_threads(args.threads)

    print(f"threads: {torch.get_num_threads()}, device {device}  (machine shared: figures as measured)")
    for dtype in (torch.float32, torch.float64):
        dh, q, T = (t.to(device) for t in _ik_inputs(args.frames, dtype))
        one = torch.ones(q.shape[0], dtype=dtype, device=device)
        t_ik = median_seconds(synchronized(lambda: _inverse_kinematics(dh, T, one, one, one), device), repeats=args.repeats)
        t_pub = median_seconds(synchronized(lambda: inverse_kinematics(dh, T), device), repeats=args.repeats)
        t_fk = median_seconds(synchronized(lambda: _forward_kinematics(dh, q), device), repeats=args.repeats)
        res = inverse_kinematics(dh, T)
        err = (_forward_kinematics(dh, res.q)[:, 6, :3, 3] - T[:, :3, 3]).norm(dim=-1).max().item()
        print(
            f"closed-form IK, {q.shape[0]} limbs, {str(dtype)[6:]}: kernel {t_ik * 1e3:.2f} ms, "
            f"public (validated) {t_pub * 1e3:.2f} ms, FK baseline {t_fk * 1e3:.2f} ms "
            f"(IK/FK {t_ik / t_fk:.2f}); max end-effector error {err:.2e} mm"
        )
    if args.scene > 0:
        import time

        sc = synthetic_scene(args.scene, seed=1)
        lj = sc.body.limb_joints
        j2 = sc.joints_2d.clone().to(device)
        j2[:, lj[:, 1]] = float("nan")  # a model without elbow/knee parts
        depth = sc.depth.to(device)
        # the process's first call also imports pytorch_kinematics and builds the body's chains
        t0 = time.perf_counter()
        synchronized(lambda: lift_pose(j2[:1], depth[:1], sc.camera, sc.body, spec=sc.spec), device)()
        cold = time.perf_counter() - t0
        res = lift_pose(j2, depth, sc.camera, sc.body, spec=sc.spec)
        dt = median_seconds(synchronized(lambda: lift_pose(j2, depth, sc.camera, sc.body, spec=sc.spec), device),
                            repeats=3, warmup=0)
        e = (res.joints_3d.cpu()[:, lj[:, 1]] - sc.joints_3d[:, lj[:, 1]]).norm(dim=-1)
        e_end = (res.joints_3d.cpu()[:, lj[:, [0, 2]].flatten()] - sc.joints_3d[:, lj[:, [0, 2]].flatten()]).norm(dim=-1)
        print(
            f"lifting, {args.scene} synthetic frames (true 2-D ends + rendered depth): elbow/knee error "
            f"median {e.median():.1f} mm, q75 {e.quantile(0.75):.1f}, q90 {e.quantile(0.9):.1f} "
            f"(arms {e[:, :2].median():.1f}, legs {e[:, 2:].median():.1f}); shoulders/hands/hips/feet median "
            f"{e_end.median():.1f} mm; {dt / args.scene * 1e3:.1f} ms per frame ({args.scene} frames per call, median "
            f"of 3; the process's first call, one frame: {cold:.2f} s)"
        )
    if args.videos > 0:
        _generator_check(args.videos)
    if args.temporal > 0:
        _temporal_check(args.temporal, args.temporal_frames)
    return 0


def _temporal_check(videos: int, frames: int, chunk: int = 4, first: int = 40) -> None:
    """Elbow/knee error with and without the temporal smoothing (``LiftingSettings.temporal_*``)
    on the synthetic generator's videos: the pipeline's settings (``configs/body/lifting.yaml``,
    default body scaled by the torso), true 2-D ends, Kinect noise; the whole video in one call
    (a Viterbi over all frames) and in calls of ``chunk`` frames (the evaluation's batch size:
    Viterbi per call plus the carry of :class:`KinematicLifter`). Videos ``first ..
    first + videos - 1`` (subject ``k + 1``, seed ``k``): held out from the videos the
    smoothing's settings were chosen on (0-7 and 3-18)."""
    import dataclasses

    cfg = sy.load_generator_config()
    rig = sy.make_rig(config=cfg)
    cam = rig.rgb
    acts = list(cfg["generator"]["activities"]) if "generator" in cfg else list(cfg["activities"])
    body = load_body("default")
    base = load_lifting_settings()
    runs = {"per frame (no smoothing)": [], "smoothed, whole video per call": [],
            f"smoothed, {chunk} frames per call + carry": []}
    jitter = {k: [] for k in runs}
    for k in range(first, first + videos):
        subj = sy.make_subject(k + 1, 0, cfg)
        v = sy.generate_video(subj, acts[k % len(acts)], frames, torch.Generator().manual_seed(k), rig, cfg)
        j2, D, lj = cam.project(v.joints_3d), v.depth.double(), subj.body.limb_joints
        j2[:, lj[:, 1]] = float("nan")  # elbows/knees from IK only
        keys = [(k, "video")] * frames
        off = dataclasses.replace(base, temporal_weight=0.0)
        outs = {
            "per frame (no smoothing)": lift_pose(j2, D, cam, body, spec=subj.spec, mask=v.mask, settings=off),
            "smoothed, whole video per call": lift_pose(j2, D, cam, body, spec=subj.spec, mask=v.mask, settings=base,
                                                        sequence=keys),
        }
        lifter = KinematicLifter(body, base, spec=subj.spec)
        parts = [lifter(j2[s:s + chunk], D[s:s + chunk], cam, mask=v.mask[s:s + chunk], sequence=keys[s:s + chunk])
                 for s in range(0, frames, chunk)]
        outs[f"smoothed, {chunk} frames per call + carry"] = (
            torch.cat([p[0] for p in parts]), torch.cat([p[2]["swivel"] for p in parts]))
        for name, r in outs.items():
            j3, sw = (r.joints_3d, r.swivel) if hasattr(r, "joints_3d") else r
            runs[name].append((j3[:, lj[:, 1]] - v.joints_3d[:, lj[:, 1]]).norm(dim=-1).flatten())
            jitter[name].append((sw[1:] - sw[:-1]).abs().flatten())
    for name, e in runs.items():
        e = torch.cat(e)
        e = e[torch.isfinite(e)]
        j = torch.cat(jitter[name])
        j = j[torch.isfinite(j)]
        print(f"lifting, synthetic generator ({videos} videos x {frames} frames), {name}: elbow/knee median "
              f"{e.median():.1f} mm, mean {e.mean():.1f}, q75 {e.quantile(0.75):.1f}, q90 {e.quantile(0.9):.1f}; "
              f"swivel change {j.mean() * 57.29578:.1f} deg/frame")


def _generator_check(videos: int, frames: int = 6) -> None:
    """Lifting on the synthetic generator's videos (Kinect noise model): the subject's own link
    lengths vs. the default body with per-frame torso scaling."""
    cfg = sy.load_generator_config()
    rig = sy.make_rig(config=cfg)
    cam = rig.rgb
    acts = list(cfg["generator"]["activities"]) if "generator" in cfg else list(cfg["activities"])
    default = load_body("default")
    errs: dict[str, list[torch.Tensor]] = {"subject lengths": [], "default body, torso-scaled": []}
    for k in range(videos):
        subj = sy.make_subject(k + 1, 0, cfg)
        v = sy.generate_video(subj, acts[k % len(acts)], frames, torch.Generator().manual_seed(k), rig, cfg)
        j2, D, lj = cam.project(v.joints_3d), v.depth.double(), subj.body.limb_joints
        j2[:, lj[:, 1]] = float("nan")  # elbows/knees from IK only
        for name, body, st in (("subject lengths", subj.body, LiftingSettings()),
                               ("default body, torso-scaled", default, LiftingSettings(scale_to_torso=True))):
            r = lift_pose(j2, D, cam, body, spec=subj.spec, mask=v.mask, settings=st)
            errs[name].append((r.joints_3d[:, lj[:, 1]] - v.joints_3d[:, lj[:, 1]]).norm(dim=-1).flatten())
    for name, e in errs.items():
        e = torch.cat(e)
        e = e[torch.isfinite(e)]
        print(f"lifting, synthetic generator ({videos} videos x {frames} frames, Kinect noise), {name}: "
              f"elbow/knee median {e.median():.1f} mm, q75 {e.quantile(0.75):.1f}, q90 {e.quantile(0.9):.1f}")


if __name__ == "__main__":
    raise SystemExit(main())
