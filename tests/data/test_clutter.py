"""Tests of dpm4d_torch.data.clutter: the generated dead-leaves negatives."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import torch

from dpm4d_torch.data.clutter import clutter_image, clutter_images
from dpm4d_torch.features.hog import gradients


def test_images_are_a_function_of_seed_and_index_only():
    a = clutter_images(3, 48, 64, seed=5)
    assert [tuple(x.shape) for x in a] == [(3, 48, 64)] * 3 and all(x.dtype == torch.uint8 for x in a)
    assert torch.equal(a[2], clutter_images(5, 48, 64, seed=5)[2])  # image i does not depend on count
    assert torch.equal(a[1], clutter_image(48, 64, seed=5, index=1))
    assert not torch.equal(a[0], a[1]) and not torch.equal(a[0], clutter_image(48, 64, seed=6))


def test_the_bits_do_not_change():
    """The training's negatives are these images: a change to the drawing changes every
    model trained with ``negatives.clutter`` and must be deliberate."""
    got = hashlib.sha256(clutter_image(60, 80, seed=0, index=0).numpy().tobytes()).hexdigest()[:16]
    assert got == _PINNED


def test_edges_at_every_scale_and_orientation():
    """Dead leaves cover the frame with edges of all orientations: the gradient energy is
    spread over the orientation bins, and no flat background is left showing."""
    im = clutter_image(240, 320, seed=1).to(torch.float64)[None]
    dx, dy = gradients(im)
    mag = torch.hypot(dx, dy).flatten()
    ang = torch.remainder(torch.atan2(dy, dx), torch.pi).flatten()
    strong = mag > 20
    assert strong.float().mean() > 0.05  # edges everywhere, not a few shapes on a wall
    hist = torch.histc(ang[strong], bins=9, min=0, max=float(torch.pi))
    share = hist / hist.sum()
    assert float(share.max()) < 0.25 and float(share.min()) > 0.05
    # no colour fills more than a third of the frame (the first fill is covered by leaves)
    flat = im[0].reshape(3, -1).T.round()
    _, counts = torch.unique(flat // 8, dim=0, return_counts=True)
    assert float(counts.max()) / flat.shape[0] < 1 / 3


@pytest.mark.parametrize("kw, match", [
    (dict(height=4, width=32), "height"), (dict(height=32, width=7.5), "width"),
    (dict(height=32, width=32, seed=-1), "seed"), (dict(height=32, width=32, index=True), "index"),
])
def test_bad_arguments_are_named(kw, match):
    with pytest.raises(ValueError, match=f"clutter_image: {match}"):
        clutter_image(**kw)
    with pytest.raises(ValueError, match="clutter_images: count"):
        clutter_images(-1)


_PINNED = "97c0f312b1ccfe92"
