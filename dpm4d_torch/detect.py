"""Command line: detect people with a mixture-of-parts model.

    python -m dpm4d_torch.detect MODEL IMAGE... --out OUT.json [--overlay DIR]
        [--depth DEPTH...] [--thresh T] [--dtype float32|float64]

MODEL is a published pose-release ``.mat`` (v1.3/v1.4) or a project checkpoint (``.pt``,
:func:`dpm4d_torch.model.checkpoint.save_checkpoint`). RGB-D models need ``--depth``, one
16-bit depth image (millimetres, 0 = no reading) per image, registered to it.

The JSON holds, per image, its detections after NMS (best first), each with ``score``,
``level``, per part ``boxes`` (x1 y1 x2 y2, inclusive), ``joints`` (box centres) — pixels
0-based, x right, y down — ``types`` (0-based) and ``parts`` (names, from the skeleton when
known). ``--overlay DIR`` writes ``DIR/<image stem>.png`` with the skeleton drawn. Files are
written atomically.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np
import torch

from dpm4d_torch.io import atomic_write_bytes
from dpm4d_torch.model.loading import load_estimator

__all__ = ["main", "load_estimator", "read_image", "read_depth", "draw_overlay"]


def read_image(path: str | os.PathLike) -> np.ndarray:
    """``H × W × 3`` uint8 RGB, or ``ValueError`` naming the file."""
    import cv2

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"IMAGE: no such file: {p}")
    im = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if im is None:
        raise ValueError(f"IMAGE: {p} is not a readable image")
    return np.ascontiguousarray(im[:, :, ::-1])


def read_depth(path: str | os.PathLike, shape: tuple[int, int]) -> np.ndarray:
    """``H × W`` float64 millimetres from a 16-bit (or 8-bit) single-channel image."""
    import cv2

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"--depth: no such file: {p}")
    d = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if d is None:
        raise ValueError(f"--depth: {p} is not a readable image")
    if d.ndim == 3:
        raise ValueError(f"--depth: {p} has {d.shape[2]} channels; expected a single-channel depth image (mm)")
    if d.shape != tuple(shape):
        raise ValueError(f"--depth: {p} is {d.shape[0]} x {d.shape[1]}, its image is {shape[0]} x {shape[1]}")
    return d.astype(np.float64)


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


def run(args) -> dict:
    """Detect on every image; returns the JSON document (also written to ``args.out``)."""
    from tqdm import tqdm

    dtype = {"float32": torch.float32, "float64": torch.float64}[args.dtype]
    est = load_estimator(args.model, argument="MODEL")[0]
    est = est.to(dtype)
    if not args.images:
        raise ValueError("IMAGE: give at least one image")
    if est.uses_depth and not args.depth:
        raise ValueError("--depth: this model uses depth (RGB-D); give one depth image per image")
    if args.depth and len(args.depth) != len(args.images):
        raise ValueError(f"--depth: {len(args.depth)} depth images for {len(args.images)} images; give one per image")
    out_path = Path(args.out)
    if not out_path.parent.is_dir():
        raise ValueError(f"--out: folder {out_path.parent} does not exist")
    overlay = Path(args.overlay) if args.overlay else None
    if overlay is not None:
        overlay.mkdir(parents=True, exist_ok=True)
    names = _part_names(est)
    parents = [int(v) for v in est.mixture.parents.tolist()]
    min_side = 5 * est.mixture.sbin
    thresh = est.mixture.thresh if args.thresh is None else float(args.thresh)
    doc = {"model": str(args.model), "thresh": thresh, "dtype": args.dtype, "parts": names, "parents": parents,
           "coordinates": "pixels, 0-based, x right, y down; boxes x1 y1 x2 y2 inclusive", "images": []}
    for k, img_path in enumerate(tqdm(args.images, desc="detect", unit="image", disable=len(args.images) < 2)):
        im = read_image(img_path)
        h, w = im.shape[:2]
        if min(h, w) < min_side:
            raise ValueError(f"IMAGE: {img_path} is {h} x {w}; the model needs at least {min_side} pixels on the short side")
        rgb = torch.from_numpy(im).permute(2, 0, 1)[None].to(dtype)
        depth = None
        if est.uses_depth:
            depth = torch.from_numpy(read_depth(args.depth[k], (h, w)))[None, None].to(dtype)
        dets = est.detect(rgb, depth, thresh)[0]
        rec = []
        for d in dets:
            rec.append({
                "score": float(d.score),
                "level": int(d.level),
                "boxes": d.boxes.double().tolist(),
                "joints": d.joints.double().tolist(),
                "types": [int(v) for v in d.types.tolist()],
                "parts": names,
            })
        doc["images"].append({"image": str(img_path), "height": h, "width": w, "detections": rec})
        if overlay is not None:
            import cv2

            ok, buf = cv2.imencode(".png", draw_overlay(im, rec, parents))
            if not ok:
                raise ValueError(f"--overlay: could not encode the overlay of {img_path}")
            atomic_write_bytes(overlay / (Path(img_path).stem + ".png"), buf.tobytes())
    atomic_write_bytes(out_path, json.dumps(doc, indent=1).encode())
    return doc


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m dpm4d_torch.detect", description=__doc__.split("\n\n")[0])
    ap.add_argument("model", help="pose-release .mat or project checkpoint .pt")
    ap.add_argument("images", nargs="+", help="RGB images")
    ap.add_argument("--out", required=True, help="output JSON")
    ap.add_argument("--overlay", default=None, help="folder for skeleton overlays (PNG)")
    ap.add_argument("--depth", nargs="*", default=None, help="one depth image (mm) per image, RGB-D models")
    ap.add_argument("--thresh", type=float, default=None, help="root score threshold (default: the model's)")
    ap.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    ap.add_argument("--compile", action="store_true",
                    help="fuse the message-passing loops with torch.compile where the C kernel does not run (it is "
                         "the default on CPU; DPM4D_NATIVE=0 turns it off): same output, compiling takes 10-35 s; "
                         "also DPM4D_COMPILE=1")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from dpm4d_torch.allocator import retain_freed_memory

    retain_freed_memory()  # per-frame buffers stay mapped (dpm4d_torch.allocator)
    if args.compile:
        from dpm4d_torch.inference.kernels import use_compiled

        use_compiled(True)
    try:
        run(args)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
