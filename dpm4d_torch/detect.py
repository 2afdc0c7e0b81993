"""Command line: detect people with a mixture-of-parts model.

    python -m dpm4d_torch.detect MODEL IMAGE... --out OUT.json [--overlay DIR]
        [--depth DEPTH... [--depth-scale S] [--focal PX]] [--thresh T] [--dtype float32|float64]
        [--device cpu|cuda|cuda:N|auto] [--max-pixels N [--downscale]]

MODEL is a published pose-release ``.mat`` (v1.3/v1.4) or a project checkpoint (``.pt``,
:func:`dpm4d_torch.model.checkpoint.save_checkpoint`). RGB-D models need ``--depth``, one
depth image per image, registered to it (0 = no reading), in millimetres, or in another
unit with ``--depth-scale`` mm per stored unit (as ``CAD60Dataset(depth_scale=...)``; ``cad60``
is Cornell's 8-bit 20000/255). A depth map whose median reading is outside 300-10000 mm is
refused, its likely unit named; RGB models refuse ``--depth``. ``--focal`` (the camera's
``fy`` in pixels) lets a model trained with ``train.part_size`` keep only poses of a person's
size in mm at the depth under their parts (:mod:`dpm4d_torch.inference.part_size`).

Images are checked before any detection: complete (a JPEG without its end marker, a PNG
without IEND is refused), and at most ``--max-pixels`` pixels (default
:data:`DEFAULT_MAX_PIXELS`, read from the file header before decoding): detection holds up to
about 0.5 KB per pixel (the 18-part BUFFY model: 1.4 GB peak RSS at 1920 x 1080, 0.65 GB at
960 x 540, 0.4 GB for the process alone), so an 8000 x 8000 image would need 11-30 GB.
``--downscale`` detects on a copy shrunk to ``--max-pixels`` instead, and maps the results
back to the image's own pixels.

The JSON holds, per image, its detections after NMS (best first), each with ``score``,
``level``, per part ``boxes`` (x1 y1 x2 y2, inclusive), ``joints`` (box centres) — pixels
0-based, x right, y down, of the image as given — ``types`` (0-based) and ``parts`` (names,
from the skeleton when known); ``overlay``, the overlay's file name. ``--overlay DIR``
writes ``DIR/<image stem>.png`` with the skeleton drawn (``<stem>-<k>.png``, k the image's
1-based position, for inputs sharing a stem). Missing numbers are ``null``. Files are
written atomically; no output may overwrite an input.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np
import torch

from dpm4d_torch._validation import (
    ConfigError,
    check_depth_units,
    check_output_dir,
    check_output_file,
    resolve_device,
    setting_int,
    setting_number,
)
from dpm4d_torch.io import atomic_write_bytes, dumps_json
from dpm4d_torch.inference.parts_on_depth import PARTS_ON_DEPTH, PARTS_ON_DEPTH_JOINTS
from dpm4d_torch.joints import CAD60_JOINT_NAMES
from dpm4d_torch.model.loading import load_estimator
from dpm4d_torch.allocator import retain_freed_memory
from dpm4d_torch.inference import kernels

__all__ = ["main", "load_estimator", "read_image", "read_depth", "draw_overlay", "image_size", "check_complete",
           "overlay_names", "DEFAULT_MAX_PIXELS"]

#: ``--max-pixels`` by default: 1920 x 1080 (2 073 600) and 1600 x 1200 fit, 2048 x 1536 does not.
DEFAULT_MAX_PIXELS = 2_100_000
_CORNELL_8BIT = 20000.0 / 255.0  # data.cad60.DEPTH_8BIT_MM_PER_UNIT


def _png_size(fh) -> tuple[int, int] | None:
    fh.seek(0)
    head = fh.read(24)
    if len(head) == 24 and head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    return None


_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _jpeg_size(fh) -> tuple[int, int] | None:
    """Width, height from the first start-of-frame marker, walking the segment lengths."""
    fh.seek(0)
    if fh.read(2) != b"\xff\xd8":
        return None
    while True:
        b = fh.read(1)
        if not b:
            return None
        if b != b"\xff":
            continue
        m = fh.read(1)
        while m == b"\xff":  # fill bytes
            m = fh.read(1)
        if not m:
            return None
        code = m[0]
        if code == 0x01 or 0xD0 <= code <= 0xD8:  # no length
            continue
        if code in (0xD9, 0xDA):  # end, or the scan without a frame header before it
            return None
        seg = fh.read(2)
        if len(seg) < 2:
            return None
        n = int.from_bytes(seg, "big")
        if code in _SOF:
            body = fh.read(5)
            if len(body) < 5:
                return None
            return int.from_bytes(body[3:5], "big"), int.from_bytes(body[1:3], "big")
        fh.seek(n - 2, 1)


def image_size(path: str | os.PathLike) -> tuple[int, int] | None:
    """``(width, height)`` of an image from its header, without decoding it: PNG and JPEG
    read here, other formats through PIL's lazy ``Image.open``; ``None`` where unknown."""
    p = Path(path)
    with open(p, "rb") as fh:
        size = _png_size(fh) or _jpeg_size(fh)
    if size is not None:
        return size
    try:
        from PIL import Image

        with Image.open(p) as im:  # reads the header only
            return tuple(int(v) for v in im.size)
    except Exception:  # noqa: BLE001  (not an image PIL knows: cv2 decides)
        return None


def check_complete(path: str | os.PathLike, name: str = "IMAGE") -> None:
    """Refuse a truncated JPEG (no end-of-image marker after its last scan) or PNG (no IEND
    chunk at its end): libjpeg decodes the part that is there with a warning only.

    Raises:
        ValueError: naming the file.
    """
    p = Path(path)
    size = p.stat().st_size
    with open(p, "rb") as fh:
        head = fh.read(8)
        fh.seek(max(0, size - 65536))
        tail = fh.read()
    if head[:2] == b"\xff\xd8":
        # entropy-coded data never holds 0xFFD9 / 0xFFDA (0xFF is stuffed): the last scan's
        # header must be followed by the end marker
        if tail.rfind(b"\xff\xd9") <= tail.rfind(b"\xff\xda"):
            raise ValueError(f"{name}: {p} is a truncated JPEG (no end-of-image marker after its last scan)")
    elif head == b"\x89PNG\r\n\x1a\n":
        if b"IEND" not in tail[-64:]:
            raise ValueError(f"{name}: {p} is a truncated PNG (no IEND chunk at its end)")


def read_image(path: str | os.PathLike, max_pixels: int | None = None) -> np.ndarray:
    """``H × W × 3`` uint8 RGB, or ``ValueError`` naming the file.

    A truncated JPEG / PNG is refused (:func:`check_complete`); with ``max_pixels``, an image
    with more pixels is refused from its header, before it is decoded.
    """
    import cv2

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"IMAGE: no such file: {p}")
    check_complete(p)
    if max_pixels is not None:
        size = image_size(p)
        if size is not None and size[0] * size[1] > max_pixels:
            raise ValueError(_too_large(p, size, max_pixels))
    im = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if im is None:
        raise ValueError(f"IMAGE: {p} is not a readable image")
    if max_pixels is not None and im.shape[0] * im.shape[1] > max_pixels:
        raise ValueError(_too_large(p, (im.shape[1], im.shape[0]), max_pixels))
    return np.ascontiguousarray(im[:, :, ::-1])


def _too_large(p: Path, size: tuple[int, int], max_pixels: int) -> str:
    w, h = size
    return (f"IMAGE: {p} is {w} x {h} = {w * h} pixels, more than --max-pixels {max_pixels} (detection holds up to "
            f"about 0.5 KB per pixel, {w * h * 500 / 1e9:.1f} GB here); give --downscale to detect on a copy of at most "
            f"{max_pixels} pixels, or a larger --max-pixels")


def read_depth(path: str | os.PathLike, shape: tuple[int, int], scale: float | None = None) -> np.ndarray:
    """``H × W`` float64 millimetres from a single-channel depth image.

    Args:
        path: the depth image (16-bit PNG in mm as Kinect tools write; 8-bit or float ones
            with ``scale``).
        shape: ``(H, W)`` of its RGB image.
        scale: mm per stored unit (``None``: 1).

    Raises:
        ValueError: naming the file: unreadable, several channels, another size, no
            reading at all, or not in millimetres (:func:`check_depth_units`).
    """
    import cv2

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"--depth: no such file: {p}")
    check_complete(p, "--depth")
    d = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if d is None:
        raise ValueError(f"--depth: {p} is not a readable image")
    if d.ndim == 3:
        raise ValueError(f"--depth: {p} has {d.shape[2]} channels; expected a single-channel depth image (mm)")
    if d.shape != tuple(shape):
        raise ValueError(f"--depth: {p} is {d.shape[0]} x {d.shape[1]}, its image is {shape[0]} x {shape[1]}")
    raw = d
    d = d.astype(np.float64)
    if not np.isfinite(d).all() or bool((d < 0).any()):
        raise ValueError(f"--depth: {p} holds negative or non-finite values; expected distances >= 0 (0 = no reading)")
    if scale is not None and scale != 1.0:
        d = d * float(scale)
    check_depth_units(d, f"--depth: {p}", scale=1.0 if scale is None else float(scale),
                      raw_max=float(raw.max()) if raw.dtype.kind in "ui" else None)
    return d


def overlay_names(images: list[str]) -> list[str]:
    """The overlay file name of every image: ``<stem>.png``, or ``<stem>-<k>.png`` (``k`` its
    1-based position) where several inputs share a stem, so that none overwrites another."""
    stems = [Path(i).stem for i in images]
    count: dict[str, int] = {}
    for st in stems:
        count[st] = count.get(st, 0) + 1
    names = [f"{st}.png" if count[st] == 1 else f"{st}-{k + 1}.png" for k, st in enumerate(stems)]
    taken = set()
    out = []
    for k, n in enumerate(names):  # a "-k" name may equal another input's own stem: extend it
        while n in taken:
            n = n[:-4] + f"-{k + 1}.png"
        taken.add(n)
        out.append(n)
    return out


def draw_overlay(rgb: np.ndarray, detections: list[dict], parents: list[int]) -> np.ndarray:
    """BGR image with each detection's skeleton (limbs parent→child, joints as dots)."""
    import cv2

    out = np.ascontiguousarray(rgb[:, :, ::-1]).copy()
    colours = [(0, 255, 0), (0, 128, 255), (255, 0, 255), (255, 255, 0)]
    for n, det in enumerate(detections):
        col = colours[n % len(colours)]
        j = np.asarray(det["joints"])
        for i, p in enumerate(parents):
            if p >= 0:
                a = tuple(int(round(v)) for v in j[p])
                b = tuple(int(round(v)) for v in j[i])
                cv2.line(out, a, b, col, 2, cv2.LINE_AA)
        for x, y in j:
            cv2.circle(out, (int(round(x)), int(round(y))), 3, (0, 0, 255), -1, cv2.LINE_AA)
    return out


def _part_names(est) -> list[str]:
    sk = est.skeleton
    names = getattr(sk, "part_names", None)
    if names and len(names) == est.mixture.num_parts:
        return list(names)
    return [f"part{i + 1}" for i in range(est.mixture.num_parts)]


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and os.path.samefile(a, b))
    except OSError:
        return False


def _check_args(args) -> dict:
    """Every argument and input file checked before the model is loaded; returns the
    settings (ConfigError / ValueError naming the argument or file)."""
    if not args.images:
        raise ConfigError("IMAGE: give at least one image")
    thresh = setting_number(args.thresh, "--thresh", optional=True)
    device = resolve_device(getattr(args, "device", "cpu"), "--device")
    support = setting_number(getattr(args, "depth_support", 0.5), "--depth-support", low=0, high=1)
    on_depth = setting_number(getattr(args, "parts_on_depth", PARTS_ON_DEPTH), "--parts-on-depth", low=0, high=4)
    on_depth_joints = [j for j in str(getattr(args, "parts_on_depth_joints", ",".join(PARTS_ON_DEPTH_JOINTS))).split(",") if j]
    if not on_depth_joints or any(j not in CAD60_JOINT_NAMES for j in on_depth_joints):
        raise ConfigError(f"--parts-on-depth-joints: expected comma-separated CAD-60 joints {list(CAD60_JOINT_NAMES)}, "
                          f"got {getattr(args, 'parts_on_depth_joints', '')!r}")
    max_pixels = setting_int(getattr(args, "max_pixels", DEFAULT_MAX_PIXELS), "--max-pixels", minimum=1)
    focal = setting_number(getattr(args, "focal", None), "--focal", low=0, low_open=True, optional=True)
    if focal is not None and not args.depth:
        raise ConfigError("--focal: given without --depth (the size band needs the depth under the parts)")
    scale = getattr(args, "depth_scale", None)
    if scale is not None:
        scale = setting_number(scale, "--depth-scale", low=0, low_open=True)
        if not args.depth:
            raise ConfigError("--depth-scale: given without --depth")
    if args.depth is not None and len(args.depth) == 0:
        raise ConfigError("--depth: give one depth image per image")
    if args.depth and len(args.depth) != len(args.images):
        raise ConfigError(f"--depth: {len(args.depth)} depth images for {len(args.images)} images; give one per image")
    out_path = check_output_file(args.out, "--out")
    if not out_path.parent.is_dir():
        raise ConfigError(f"--out: folder {out_path.parent} does not exist")
    overlay = check_output_dir(args.overlay, "--overlay") if args.overlay else None
    names = overlay_names(list(args.images))
    inputs = [Path(args.model)] + [Path(i) for i in args.images] + [Path(d) for d in (args.depth or [])]
    targets = [("--out", out_path)] + ([("--overlay", overlay / n) for n in names] if overlay is not None else [])
    for flag, t in targets:
        for i in inputs:
            if _same_file(t, i):
                raise ConfigError(f"{flag}: {t} is an input ({i}); it would be overwritten: choose another output")
    sizes = []
    for img in args.images:
        p = Path(img)
        if not p.is_file():
            raise ValueError(f"IMAGE: no such file: {p}")
        check_complete(p)
        size = image_size(p)
        if size is not None and size[0] * size[1] > max_pixels and not args.downscale:
            raise ValueError(_too_large(p, size, max_pixels))
        sizes.append(size)
    for d in args.depth or []:
        if not Path(d).is_file():
            raise ValueError(f"--depth: no such file: {d}")
    return {"thresh": thresh, "device": device, "depth_support": support, "parts_on_depth": on_depth,
            "parts_on_depth_joints": on_depth_joints, "max_pixels": max_pixels, "scale": scale, "out": out_path, "overlay": overlay,
            "names": names, "focal": focal}


def _shrunk(h: int, w: int, max_pixels: int) -> tuple[int, int]:
    """The largest ``(h', w')`` of the same aspect with ``h' w' <= max_pixels``."""
    f = (max_pixels / (h * w)) ** 0.5
    hh, ww = max(1, int(h * f)), max(1, int(w * f))
    while hh * ww > max_pixels:
        hh, ww = max(1, hh - 1), max(1, int(round(w * (hh - 1) / h)))
    return hh, ww


def _to_original(xy: list, sx: float, sy: float) -> list:
    """Pixel coordinates of the shrunk copy in the original image (pixel centres map to pixel
    centres: ``x = (x' + 0.5) sx - 0.5``)."""
    return [[(v + 0.5) * (sx if i % 2 == 0 else sy) - 0.5 for i, v in enumerate(row)] for row in xy]


def run(args) -> dict:
    """Detect on every image; returns the JSON document (also written to ``args.out``)."""
    from tqdm import tqdm

    dtype = {"float32": torch.float32, "float64": torch.float64}[args.dtype]
    checked = _check_args(args)
    est = load_estimator(args.model, argument="MODEL")[0]
    device = checked["device"]
    est = est.to(device=device, dtype=dtype)
    est.depth_support = checked["depth_support"]
    if est.uses_depth:  # off where no part of the skeleton maps to those joints
        est.set_parts_on_depth(checked["parts_on_depth"], checked["parts_on_depth_joints"])
    if est.uses_depth and not args.depth:
        raise ValueError("--depth: this model uses depth (RGB-D); give one depth image per image (millimetres, "
                         "registered to the image)")
    if args.depth and not est.uses_depth:
        raise ConfigError(f"--depth: {args.model} is an RGB model (it does not use depth); leave --depth out")
    out_path, overlay, names = checked["out"], checked["overlay"], checked["names"]
    max_pixels = checked["max_pixels"]
    if overlay is not None:
        overlay.mkdir(parents=True, exist_ok=True)
    parts = _part_names(est)
    parents = [int(v) for v in est.mixture.parents.tolist()]
    min_side = 5 * est.mixture.sbin
    thresh = est.mixture.thresh if checked["thresh"] is None else float(checked["thresh"])
    doc = {"model": str(args.model), "thresh": thresh, "dtype": args.dtype, "parts": parts, "parents": parents,
           "coordinates": "pixels, 0-based, x right, y down; boxes x1 y1 x2 y2 inclusive", "images": []}
    for k, img_path in enumerate(tqdm(args.images, desc="detect", unit="image", disable=len(args.images) < 2)):
        im = read_image(img_path, None if args.downscale else max_pixels)
        h, w = im.shape[:2]
        depth_np = read_depth(args.depth[k], (h, w), checked["scale"]) if est.uses_depth else None
        det_im = im
        if h * w > max_pixels:  # --downscale
            import cv2

            hh, ww = _shrunk(h, w, max_pixels)
            det_im = cv2.resize(im, (ww, hh), interpolation=cv2.INTER_AREA)
            if depth_np is not None:
                depth_np = cv2.resize(depth_np, (ww, hh), interpolation=cv2.INTER_NEAREST)
        dh, dw = det_im.shape[:2]
        if min(dh, dw) < min_side:
            raise ValueError(f"IMAGE: {img_path} is {dh} x {dw}{' after --downscale' if det_im is not im else ''}; the model "
                             f"needs at least {min_side} pixels on the short side")
        rgb = torch.from_numpy(np.ascontiguousarray(det_im)).permute(2, 0, 1)[None].to(device=device, dtype=dtype)
        depth = torch.from_numpy(depth_np)[None, None].to(device=device, dtype=dtype) if depth_np is not None else None
        # the size band (a model's part_size_range) needs the focal length of the image detected on
        focal = None if checked["focal"] is None else checked["focal"] * dh / h
        dets = est.detect(rgb, depth, thresh, focal=focal)[0]
        sx, sy = w / dw, h / dh
        rec = []
        for d in dets:
            boxes, joints = d.boxes.double().tolist(), d.joints.double().tolist()
            if det_im is not im:
                # inclusive boxes: the outer pixel edges map, then back to inclusive centres
                boxes = [[(b[0] - 0.5) * sx + 0.5, (b[1] - 0.5) * sy + 0.5, (b[2] + 0.5) * sx - 0.5, (b[3] + 0.5) * sy - 0.5]
                         for b in boxes]
                joints = _to_original(joints, sx, sy)
            rec.append({
                "score": float(d.score),
                "level": int(d.level),
                "boxes": boxes,
                "joints": joints,
                "types": [int(v) for v in d.types.tolist()],
                "parts": parts,
            })
        entry = {"image": str(img_path), "height": h, "width": w, "detections": rec}
        if det_im is not im:
            entry["detected_at"] = {"height": dh, "width": dw}
        if overlay is not None:
            import cv2

            ok, buf = cv2.imencode(".png", draw_overlay(im, rec, parents))
            if not ok:
                raise ValueError(f"--overlay: could not encode the overlay of {img_path}")
            atomic_write_bytes(overlay / names[k], buf.tobytes())
            entry["overlay"] = names[k]
        doc["images"].append(entry)
    atomic_write_bytes(out_path, dumps_json(doc, indent=1).encode())
    return doc


def _depth_scale(text: str) -> float:
    if text.lower() in ("cad60", "cornell"):
        return _CORNELL_8BIT
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected mm per stored unit (a number, or cad60), got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m dpm4d_torch.detect", description=__doc__.split("\n\n")[0])
    ap.add_argument("model", help="pose-release .mat or project checkpoint .pt")
    ap.add_argument("images", nargs="+", help="RGB images")
    ap.add_argument("--out", required=True, help="output JSON")
    ap.add_argument("--overlay", default=None, help="folder for skeleton overlays (PNG)")
    ap.add_argument("--depth", nargs="*", default=None, help="one depth image (mm) per image, RGB-D models")
    ap.add_argument("--depth-scale", type=_depth_scale, default=None, metavar="S",
                    help="mm per stored depth unit (as CAD60Dataset's depth_scale): 1000 for metres, 'cad60' for "
                         "Cornell's 8-bit PNGs (20000/255); default 1")
    ap.add_argument("--thresh", type=float, default=None, help="root score threshold (default: the model's)")
    ap.add_argument("--depth-support", type=float, default=0.5, metavar="F",
                    help="RGB-D models: keep a detection only where this fraction of its parts has a depth reading "
                         "at its centre (default 0.5; 0: off)")
    ap.add_argument("--parts-on-depth", type=float, default=PARTS_ON_DEPTH, metavar="F",
                    help="RGB-D models: place the parts of --parts-on-depth-joints only where a depth reading lies "
                         f"within F x their box side of their box centre, or beyond the image (default {PARTS_ON_DEPTH}; 0: off)")
    ap.add_argument("--parts-on-depth-joints", default=",".join(PARTS_ON_DEPTH_JOINTS), metavar="J,J",
                    help=f"CAD-60 joints whose parts --parts-on-depth constrains (default {','.join(PARTS_ON_DEPTH_JOINTS)})")
    ap.add_argument("--focal", type=float, default=None, metavar="PX",
                    help="RGB-D models: the camera's focal length in pixels (fy); with it a model trained with "
                         "train.part_size keeps only poses of a person's size at the depth under their parts")
    ap.add_argument("--max-pixels", type=int, default=DEFAULT_MAX_PIXELS, metavar="N",
                    help=f"refuse larger images, from their header (default {DEFAULT_MAX_PIXELS}: 1920 x 1080 fits; "
                         "detection holds up to about 0.5 KB per pixel)")
    ap.add_argument("--downscale", action="store_true",
                    help="detect on a copy of a larger image shrunk to --max-pixels (results in its own pixels)")
    ap.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    ap.add_argument("--device", default="cpu",
                    help="where the model runs: cpu (default), cuda, cuda:N, or auto (cuda when there is one); "
                         "CUDA runs the tensor code (the C kernels are CPU only), same detections to rounding")
    ap.add_argument("--compile", action="store_true",
                    help="fuse the message-passing loops with torch.compile where the C kernel does not run (it is "
                         "the default on CPU; DPM4D_NATIVE=0 turns it off): same output, compiling takes 10-35 s; "
                         "also DPM4D_COMPILE=1")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    retain_freed_memory()  # per-frame buffers stay mapped (dpm4d_torch.allocator)
    if args.compile:
        kernels.use_compiled(True)
    try:
        run(args)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
