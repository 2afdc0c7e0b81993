"""The test frames: a dataset's items collated into batches of equal-size frames."""

from __future__ import annotations

from typing import Any, Sequence

import torch


def _to_chw_float(x: Any, name: str, channels: int) -> torch.Tensor:
    t = torch.as_tensor(x)
    if t.dim() == 2:
        t = t[None]
    elif t.dim() == 3 and t.shape[0] != channels and t.shape[-1] == channels:
        t = t.permute(2, 0, 1)
    if t.dim() != 3 or t.shape[0] != channels:
        raise ValueError(f"{name}: expected ({channels}, H, W) or (H, W, {channels}), got {tuple(t.shape)}")
    return t.to(torch.float64) if not t.is_floating_point() else t


def collate_frames(items: Sequence[dict]) -> list[dict]:
    """Collate dataset items into batches of equal-size frames.

    Args:
        items: dataset items (dicts) with ``rgb`` ``(3, H, W)`` or ``(H, W, 3)`` (uint8 or
            float 0..255), ``depth`` ``(1, H, W)`` / ``(H, W)`` millimetres (optional),
            ``joints_2d`` ``(J, 2)`` pixels and ``joints_3d`` ``(J, 3)`` mm (optional), and
            any other keys (kept as lists).

    Returns:
        One dict per distinct ``(H, W)`` (in order of first appearance), with ``rgb``
        ``(B, 3, H, W)`` float64, ``depth`` ``(B, 1, H, W)`` float64 or ``None``,
        ``joints_2d`` ``(B, J, 2)``, ``joints_3d`` ``(B, J, 3)`` or ``None``, ``index``
        (positions in ``items``) and the other keys as lists.
    """
    groups: dict[tuple[int, int], list[int]] = {}
    rgbs = []
    for i, it in enumerate(items):
        if not isinstance(it, dict) or "rgb" not in it:
            raise ValueError(f"items[{i}]: expected a dict with an 'rgb' entry")
        rgb = _to_chw_float(it["rgb"], f"items[{i}]['rgb']", 3)
        rgbs.append(rgb)
        groups.setdefault(tuple(rgb.shape[-2:]), []).append(i)
    out = []
    for size, idx in groups.items():
        batch: dict[str, Any] = {"rgb": torch.stack([rgbs[i] for i in idx]), "index": idx}
        first = items[idx[0]]
        if first.get("depth") is not None:
            batch["depth"] = torch.stack([_to_chw_float(items[i]["depth"], f"items[{i}]['depth']", 1) for i in idx])
        else:
            batch["depth"] = None
        for key in ("joints_2d", "joints_3d"):
            if first.get(key) is not None:
                batch[key] = torch.stack([torch.as_tensor(items[i][key], dtype=torch.float64) for i in idx])
            else:
                batch[key] = None
        for key in first:
            if key in batch:
                continue
            vals = [items[i].get(key) for i in idx]
            if all(isinstance(v, torch.Tensor) for v in vals) and len({tuple(v.shape) for v in vals}) == 1:
                batch[key] = torch.stack(vals)
            else:
                batch[key] = vals
        out.append(batch)
    return out
