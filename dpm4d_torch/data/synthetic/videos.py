"""Videos: a subject's activity planned in a room and rendered in chunks of frames."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import torch

from dpm4d_torch.geometry.camera import CameraRig
from dpm4d_torch.kinematics import polisphere as ps
from dpm4d_torch.data.synthetic.config import _bern, _pick, _rng, _threads, _u
from dpm4d_torch.data.synthetic.subjects import SyntheticSubject
from dpm4d_torch.data.synthetic.room import Room, make_room, render_room
from dpm4d_torch.data.synthetic.motion import _pose_in_room, _transform, activity_motion
from dpm4d_torch.data.synthetic.kinect import _kinect_depth, _kinect_kwargs
from dpm4d_torch.data.synthetic.appearance import _person_albedo


@dataclass
class SyntheticVideo:
    """One generated video, everything as tensors (T frames).

    Attributes:
        activity: the activity name.
        rgb: ``(T, 3, H, W)`` uint8; depth: ``(T, 1, H_d, W_d)`` float32 mm (Kinect model,
            whole mm, 0 = no reading); true_depth: the same before the sensor model;
        mask: ``(T, 1, H_d, W_d)`` bool, person is the nearest surface (depth image);
        mask_rgb: ``(T, 1, H, W)`` bool, the same in the RGB image;
        joints_3d: ``(T, 15, 3)`` float64 mm, depth camera frame (y down);
        orientations: ``(T, 11, 3, 3)`` float64, depth camera frame;
        room: the scene; person_distance: TORSO z (mm) in the RGB camera at frame 0.
    """

    activity: str
    rgb: torch.Tensor
    depth: torch.Tensor
    true_depth: torch.Tensor
    mask: torch.Tensor
    mask_rgb: torch.Tensor
    joints_3d: torch.Tensor
    orientations: torch.Tensor
    room: Room
    person_distance: float


def _fits(c: torch.Tensor, r: torch.Tensor, camera, margin: float) -> bool:
    lo, hi = ps.sphere_boxes(c, r, camera)
    return bool(
        (lo[..., 0] >= margin).all() and (lo[..., 1] >= margin).all()
        and (hi[..., 0] <= camera.width - 1 - margin).all() and (hi[..., 1] <= camera.height - 1 - margin).all()
    )


def generate_video(
    subject: SyntheticSubject,
    activity: str,
    frames: int,
    g: torch.Generator,
    rig: CameraRig,
    config: Mapping,
    person: bool = True,
) -> SyntheticVideo:
    """Generate one video of ``subject`` doing ``activity`` (or, ``person=False``, the empty room).

    Args:
        subject: from :func:`make_subject`.
        activity: a key of ``generator.activities``.
        frames: number of frames T (>= 1).
        g: random generator (consumed deterministically).
        rig: cameras (:func:`make_rig`).
        config: :func:`load_generator_config` output.
        person: render the person (False: empty scene, e.g. for negatives).

    Returns:
        a :class:`SyntheticVideo`.

    Runs with one torch thread (see ``_threads``) and restores the caller's setting.
    """
    with _threads(1):
        return _generate_video(subject, activity, frames, g, rig, config, person)


def _generate_video(subject, activity, frames, g, rig, config, person) -> SyntheticVideo:
    plan = _plan_video(subject, activity, frames, g, rig, config, person)
    parts = [_render_chunk(plan, s, min(frames, s + _CHUNK)) for s in range(0, frames, _CHUNK)]
    cat = {k: torch.cat([p[k] for p in parts]) for k in parts[0]}
    return SyntheticVideo(
        activity=activity, rgb=cat["rgb"], depth=cat["depth"], true_depth=cat["true_depth"], mask=cat["mask"],
        mask_rgb=cat["mask_rgb"], joints_3d=plan.joints_3d, orientations=plan.orientations, room=plan.room,
        person_distance=plan.person_distance,
    )


_CHUNK = 16  # frames rendered at once


@dataclass
class _Plan:
    """Everything fixed for a video before its frames are rendered (chunk by chunk)."""

    subject: SyntheticSubject
    rig: CameraRig
    g: torch.Generator
    person: bool
    room: Room
    cfr: torch.Tensor
    cfd: torch.Tensor
    registered: bool
    c_room: torch.Tensor
    r_room: torch.Tensor
    root: torch.Tensor
    head_room: torch.Tensor
    joints_3d: torch.Tensor
    orientations: torch.Tensor
    person_distance: float
    room_rgb: torch.Tensor
    room_d_rgb: torch.Tensor
    room_d_dep: torch.Tensor
    noise_bank: torch.Tensor
    blur: torch.Tensor | None
    border: tuple
    light: torch.Tensor
    kinect: dict


def _plan_video(subject, activity, frames, g, rig, config, person) -> _Plan:
    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 1:
        raise ValueError(f"frames: expected a positive int, got {frames!r}")
    gc = config["generator"]
    sc = gc["scene"]
    fps = float(gc["fps"])
    depth_from_rgb = torch.linalg.inv(rig.transform(torch.float64))
    margin = float(sc["margin_px"])
    coll_margin = float(gc["collision_margin"])
    # motion, softened until no two non-adjacent parts interpenetrate
    mg = torch.Generator().manual_seed(int(torch.randint(1 << 62, (), generator=g)))
    state = mg.get_state()
    scale = 1.0
    for _ in range(6):
        mg.set_state(state)
        motion = activity_motion(activity, subject.body, frames, fps, mg, config, scale)
        joints, ori, c, r, root = _pose_in_room(subject, motion, 0.0, 3000.0)
        if not bool(ps.collisions(c, r, subject.spec.part_id, subject.spec.adjacent, coll_margin).any()):
            break
        scale *= 0.8
    # a close person (scene.close) may leave the frame (head, hands or feet): only the torso
    # must be in view; otherwise the whole body
    close = person and float(sc.get("close", 0.0)) > 0 and _bern(g, float(sc["close"]))
    in_view = _torso_spheres(subject) if close else slice(None)
    # placement: push the person back until what must be in view is, in both cameras
    for attempt in range(40):
        px = _rng(g, sc["lateral"])
        pz = _rng(g, sc["close_distance"] if close else sc["distance"])
        room = make_room(g, config, px, pz, aim_height=0.5 * subject.height)
        while True:
            cfr = room.cam_from_room()
            cfd = depth_from_rgb @ cfr
            _, _, c_room, r_room, _ = _pose_in_room(subject, motion, px, pz)
            c_in, r_in = c_room[:, in_view], r_room[:, in_view]
            ok = not person or (_fits(_transform(cfr, c_in), r_in, rig.rgb, margin)
                                and _fits(_transform(cfd, c_in), r_in, rig.depth, margin))
            if ok or pz >= float(sc["max_distance"]):
                break
            pz += 150.0
            px *= 0.85
        if ok:
            break
    else:
        raise ValueError(f"could not place subject {subject.index} ({activity}) wholly in view; widen generator.scene")
    room = _refit_room(room, pz, config)
    joints, ori, c_room, r_room, root = _pose_in_room(subject, motion, px, pz)
    spec = gc["activities"][activity]
    if person and isinstance(spec, Mapping) and spec.get("seat"):
        room = _with_seat(room, subject, c_room, r_room, g, config)
    cfr = room.cam_from_room()
    cfd = depth_from_rgb @ cfr
    f32 = torch.float32
    room_d_rgb, room_rgb = render_room(room, rig.rgb, cfr, f32)
    if rig.depth == rig.rgb and torch.equal(cfd, cfr):
        room_d_dep = room_d_rgb
    else:
        room_d_dep, _ = render_room(room, rig.depth, cfd, f32, colour=False)
    H, W = rig.rgb.height, rig.rgb.width
    registered = rig.depth == rig.rgb and torch.equal(cfd, cfr)
    noise_bank = float(gc["rgb_noise"]) * torch.randn(3, H, W, generator=g, dtype=f32)
    sb = float(gc.get("rgb_blur", 0.0))
    blur = None
    if sb > 0:
        k = torch.exp(-torch.tensor([1.0, 0.0, 1.0], dtype=f32) / (2 * sb * sb))
        blur = k / k.sum()
    border = tuple(int(v) for v in gc["kinect"].get("border_px", [0, 0])) if registered else (0, 0)
    light = (cfr[:3, :3] @ room.light).to(f32)
    return _Plan(
        subject=subject, rig=rig, g=g, person=person, room=room, cfr=cfr, cfd=cfd, registered=registered,
        c_room=c_room, r_room=r_room, root=root, head_room=ori[:, 0], joints_3d=_transform(cfd, joints), orientations=cfd[:3, :3] @ ori,
        person_distance=float(_transform(cfr, joints[:1])[0, 2, 2]), room_rgb=room_rgb.reshape(3, H * W),
        room_d_rgb=room_d_rgb.reshape(H * W), room_d_dep=room_d_dep.reshape(-1), noise_bank=noise_bank,
        blur=blur, border=border, light=light / light.norm(), kinect=_kinect_kwargs(config),
    )


def _render_chunk(plan: _Plan, s: int, e: int) -> dict[str, torch.Tensor]:
    """Frames ``s .. e-1`` of a planned video: rgb, depth, true_depth, mask, mask_rgb."""
    f32 = torch.float32
    rig, subject, g = plan.rig, plan.subject, plan.g
    H, W = rig.rgb.height, rig.rgb.width
    Hd, Wd = rig.depth.height, rig.depth.width
    n = e - s
    amb = float(plan.room.ambient)
    head_idx = int((subject.spec.part_id == ps.PART_NAMES.index("head")).nonzero()[0, 0])
    rgb = plan.room_rgb.expand(n, 3, H * W).clone()
    d_true = plan.room_d_dep.expand(n, Hd * Wd).clone()
    m = torch.zeros(n, Hd * Wd, dtype=torch.bool)
    m_rgb = torch.zeros(n, H * W, dtype=torch.bool)
    if plan.person:
        cc = _transform(plan.cfr, plan.c_room[s:e]).to(f32)
        rr = plan.r_room[s:e].to(f32)
        hits = ps.render_hits(cc, rr, subject.spec.part_id, rig.rgb, H, W)
        root_cam = (plan.cfr.unsqueeze(0) @ plan.root[s:e]).to(f32)
        head_rot = (plan.cfr[:3, :3] @ plan.head_room[s:e]).to(f32)
        alb = _person_albedo(subject, hits, root_cam, cc[:, head_idx], rr[:, head_idx], head_rot)
        lam = (hits.normal @ plan.light).clamp_min(0)
        shaded = alb * (amb + (1 - amb) * lam).unsqueeze(-1)
        bg = plan.room_d_rgb[hits.pixel]
        front = (bg == 0) | (hits.depth < bg)
        rgb[hits.batch[front], :, hits.pixel[front]] = shaded[front]
        m_rgb[hits.batch[front], hits.pixel[front]] = True
        if plan.registered:
            hd = hits
        else:
            hd = ps.render_hits(_transform(plan.cfd, plan.c_room[s:e]).to(f32), rr, None, rig.depth, Hd, Wd)
        bgd = plan.room_d_dep[hd.pixel]
        fd = (bgd == 0) | (hd.depth < bgd)
        d_true[hd.batch[fd], hd.pixel[fd]] = hd.depth[fd]
        m[hd.batch[fd], hd.pixel[fd]] = True
    d_true = d_true.view(n, 1, Hd, Wd)
    rgb = rgb.view(n, 3, H, W)
    if plan.blur is not None:  # the colour camera's softness (separable 3-tap Gaussian)
        k = plan.blur
        rgb = torch.nn.functional.pad(rgb, (1, 1, 1, 1), mode="replicate")
        rgb = torch.nn.functional.conv2d(rgb, k.view(1, 1, 1, 3).expand(3, 1, 1, 3), groups=3)
        rgb = torch.nn.functional.conv2d(rgb, k.view(1, 1, 3, 1).expand(3, 1, 3, 1), groups=3)
    # sensor noise: a bank of Gaussian noise drawn once per video, cyclically shifted by a
    # random offset per frame (cheaper than fresh draws, still different in every frame)
    rgb_out = torch.empty(n, 3, H, W, dtype=torch.uint8)
    for i in range(n):
        dy, dx = (int(v) for v in torch.randint(0, 1 << 16, (2,), generator=g))
        noise = torch.roll(plan.noise_bank, (dy % H, dx % W), (1, 2))
        rgb_out[i] = (rgb[i] * 255.0 + noise).round_().clamp_(0, 255).to(torch.uint8)
    kin = plan.kinect
    depth = _kinect_depth(d_true, float(rig.depth.fx), g, kin["focal_px"], kin["baseline_mm"],
                          kin["disparity_step_px"], kin["disparity_noise_px"], kin["min_mm"], kin["max_mm"],
                          kin["shadow"], kin["edge_jump_mm"], kin["edge_drop"], kin["random_drop"])
    top, right = plan.border
    if top > 0:  # the zero bands a registered Kinect leaves at the top and right
        depth[:, :, :top] = 0
    if right > 0:
        depth[:, :, :, Wd - right:] = 0
    return {"rgb": rgb_out, "depth": depth, "true_depth": d_true, "mask": m.view(n, 1, Hd, Wd),
            "mask_rgb": m_rgb.view(n, 1, H, W)}


def _torso_spheres(subject: SyntheticSubject) -> torch.Tensor:
    """Indices of the torso's spheres (what a close, truncated person keeps in view)."""
    return (subject.spec.part_id == ps.PART_NAMES.index("torso")).nonzero().squeeze(1)


def _with_seat(room: Room, subject: SyntheticSubject, c_room: torch.Tensor, r_room: torch.Tensor,
               g: torch.Generator, config: Mapping) -> Room:
    """A chair under a seated person (an activity with ``seat: true``): a seat block whose top
    touches the lowest point of the thighs over the video, and a backrest behind the hips."""
    from dataclasses import replace

    thighs = [ps.PART_NAMES.index(n) for n in ("left_thigh", "right_thigh")]
    sel = torch.isin(subject.spec.part_id, torch.tensor(thighs))
    c, r = c_room[:, sel], r_room[:, sel]
    top = float((c[..., 1] + r).amax())  # y down: the thighs' lowest point
    x0, x1 = float((c[..., 0] - r).amin()) - 60.0, float((c[..., 0] + r).amax()) + 60.0
    z0, z1 = float((c[..., 2] - r).amin()) + 40.0, float((c[..., 2] + r).amax()) + 80.0
    back = _u(g, 380, 520)
    seat = [[x0, top, z0], [x1, 0.0, z1]]
    rest = [[x0, top - back, z1], [x1, top, z1 + 50.0]]
    colour = _pick(g, config["generator"]["scene"]["wood"])
    boxes = torch.cat([room.boxes, torch.tensor([seat, rest], dtype=torch.float64)])
    cols = torch.cat([room.box_colours, torch.tensor([colour, colour], dtype=torch.float64)])
    return replace(room, boxes=boxes, box_colours=cols)


def _refit_room(room: Room, pz: float, config: Mapping) -> Room:
    """Keep the back wall (and what stands against it) behind a person that was pushed back.
    Occluders need no change: the person only ever moves away from the camera."""
    from dataclasses import replace

    sc = config["generator"]["scene"]
    lo = float(sc["back_wall_gap"][0])
    back = max(room.back_wall, pz + lo)
    boxes = room.boxes.clone()
    for b in range(boxes.shape[0]):
        if float(boxes[b, 1, 2]) >= room.back_wall - 1e-6:  # against the back wall: follow it
            d = float(boxes[b, 1, 2] - boxes[b, 0, 2])
            boxes[b, 1, 2] = back
            boxes[b, 0, 2] = back - d
    return replace(room, back_wall=back, boxes=boxes)
