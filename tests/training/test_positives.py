"""Tests of training.positives: sizes, flips, rotations, placements, overlap masks."""

import itertools

import pytest
import torch

from dpm4d_torch.training import positives as pos

DTYPES = [torch.float32, torch.float64]


@pytest.mark.parametrize("dtype", DTYPES)
def test_box_size_from_joints(dtype):
    j = torch.tensor([[[10.0, 20.0], [30.0, 100.0], [15.0, 50.0]]], dtype=dtype)
    assert pos.box_size_from_joints(j, 0.25).tolist() == [20.0]
    vis = torch.tensor([[True, False, True]])
    assert pos.box_size_from_joints(j, 0.5, vis).tolist() == [15.0]
    with pytest.raises(ValueError, match="visible"):
        pos.box_size_from_joints(j, 0.5, torch.tensor([[True, False, False]]))


@pytest.mark.parametrize("dtype", DTYPES)
def test_part_boxes_and_iou(dtype):
    p = torch.tensor([[10.0, 10.0], [20.0, 30.0]], dtype=dtype)
    b = pos.part_boxes(p, 5.0)
    assert b.tolist() == [[8, 8, 12, 12], [18, 28, 22, 32]]
    torch.testing.assert_close(pos.box_iou(b[0], b[0]), torch.tensor(1.0, dtype=dtype))
    shifted = b[0] + torch.tensor([2.0, 0, 2.0, 0], dtype=dtype)
    # inclusive: 3 of 5 columns overlap -> 15 / (25 + 25 - 15)
    torch.testing.assert_close(pos.box_iou(b[0], shifted), torch.tensor(15 / 35, dtype=dtype))
    assert float(pos.box_iou(b[0], b[1])) == 0.0


@pytest.mark.parametrize("dtype", DTYPES)
def test_flip_twice_is_identity_and_swaps_parts(dtype):
    g = torch.Generator().manual_seed(0)
    rgb = torch.randint(0, 256, (3, 12, 17), generator=g, dtype=torch.uint8)
    depth = torch.rand(1, 12, 17, generator=g, dtype=dtype) * 1000
    pts = torch.tensor([[3.0, 4.0], [10.0, 5.0], [8.0, 8.0]], dtype=dtype)
    perm = [1, 0, 2]
    r, d, p = pos.flip_example(rgb, depth, pts, perm)
    assert torch.equal(r[:, :, 0], rgb[:, :, -1])
    # the mirror's part 0 is the mirrored point of part 1
    assert p[0].tolist() == [16 - 10.0, 5.0] and p[2].tolist() == [8.0, 8.0]
    r2, d2, p2 = pos.flip_example(r, d, p, perm)
    assert torch.equal(r2, rgb) and torch.equal(d2, depth) and torch.equal(p2, pts)
    with pytest.raises(ValueError, match="flip_perm"):
        pos.flip_example(rgb, depth, pts, [0, 0, 2])


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("angle", [-15.0, 7.5, 15.0])
def test_rotation_moves_a_blob_with_its_point(dtype, angle):
    h, w = 60, 80
    img = torch.zeros(3, h, w, dtype=dtype)
    yy, xx = torch.meshgrid(torch.arange(h, dtype=dtype), torch.arange(w, dtype=dtype), indexing="ij")
    p0 = torch.tensor([55.0, 20.0], dtype=dtype)
    blob = torch.exp(-((xx - p0[0]) ** 2 + (yy - p0[1]) ** 2) / 8.0)
    img[:] = blob
    pts = torch.stack([p0, torch.tensor([30.0, 40.0], dtype=dtype)])
    depth = torch.where(blob > 0.5, 1500.0, 0.0).to(dtype)[None]
    r, d, p = pos.rotate_example(img, depth, pts, angle, center=torch.tensor([40.0, 30.0]))
    m = r[0]
    cx = float((m * xx).sum() / m.sum())
    cy = float((m * yy).sum() / m.sum())
    assert abs(cx - float(p[0, 0])) < 0.05 and abs(cy - float(p[0, 1])) < 0.05
    # counter-clockwise on screen: a point right of the centre moves up (y decreases)
    assert float(p[0, 1]) < 20.0 if angle > 0 else float(p[0, 1]) > 20.0
    # depth is resampled by nearest neighbour: only values that existed
    assert set(d.unique().tolist()) <= {0.0, 1500.0}
    # rotating back returns the points
    _, _, back = pos.rotate_example(r, d, p, -angle, center=torch.tensor([40.0, 30.0]))
    torch.testing.assert_close(back, pts)


def test_rotation_of_uint8_keeps_dtype():
    rgb = torch.full((3, 10, 10), 200, dtype=torch.uint8)
    r, d, _ = pos.rotate_example(rgb, None, torch.tensor([[5.0, 5.0], [6.0, 6.0]]), 7.5)
    assert r.dtype == torch.uint8 and d is None and int(r[0, 5, 5]) == 200


@pytest.mark.parametrize("dtype", DTYPES)
def test_augment_gives_ten(dtype):
    rgb = torch.zeros(3, 20, 20, dtype=torch.uint8)
    out = pos.augment_example(rgb, None, torch.tensor([[5.0, 5.0], [12.0, 14.0]], dtype=dtype), [1, 0])
    assert len(out) == 10
    assert torch.equal(out[0][2], torch.tensor([[5.0, 5.0], [12.0, 14.0]], dtype=dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_label_placement_inverts_detection_boxes(dtype):
    scales = torch.tensor([4.0, 4.0 * 2 ** 0.2, 4.0 * 2 ** 0.4, 8.0], dtype=torch.float64)
    pad, fs = 3, 5
    for level, x, y in [(0, 7, 9), (3, 4, 12), (2, 10, 5)]:
        sc = float(scales[level])
        x1, y1 = (x - pad) * sc, (y - pad) * sc
        centre = torch.tensor([[x1 + (fs * sc - 1) / 2, y1 + (fs * sc - 1) / 2]], dtype=dtype)
        lv, cells = pos.label_placement(centre, fs * sc, scales, pad, pad, fs)
        assert lv == level and cells.tolist() == [[x, y]]


@pytest.mark.parametrize("dtype", DTYPES)
def test_overlap_masks_match_naive_loop(dtype):
    scales = torch.tensor([4.0, 6.0], dtype=torch.float64)
    shapes = [(14, 16), (10, 11)]
    lb = pos.part_boxes(torch.tensor([[20.0, 18.0], [30.0, 40.0]], dtype=dtype), 20.0)
    masks = pos.overlap_masks(lb, shapes, scales, 3, 3, 5, 0.3)
    for l, (h, w) in enumerate(shapes):
        sc = float(scales[l])
        assert masks[l].shape == (2, h - 4, w - 4)
        for p, y, x in itertools.product(range(2), range(h - 4), range(w - 4)):
            x1, y1 = (x - 3) * sc, (y - 3) * sc
            box = torch.tensor([x1, y1, x1 + 5 * sc - 1, y1 + 5 * sc - 1], dtype=torch.float64)
            want = float(pos.box_iou(box, lb[p].double())) > 0.3
            assert bool(masks[l][p, y, x]) == want
        assert masks[l].any()


def test_background_boxes():
    boxes = pos.background_boxes(240, 320, [100, 40, 200, 220], min_size=40)
    assert (0, 0, 99, 239) in boxes and (201, 0, 319, 239) in boxes
    assert all(not (b[0] <= 200 and b[2] >= 100 and b[1] <= 220 and b[3] >= 40) for b in boxes)
    assert pos.background_boxes(100, 100, [5, 5, 95, 95], min_size=10) == []


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("factor,angle", [(0.5, 0.0), (1.0, 15.0), (0.6, -7.5), (1.5, 0.0)])
def test_warp_crop_moves_a_blob_with_its_point(dtype, factor, angle):
    h, w = 90, 120
    yy, xx = torch.meshgrid(torch.arange(h, dtype=dtype), torch.arange(w, dtype=dtype), indexing="ij")
    p0 = torch.tensor([70.0, 40.0], dtype=dtype)
    blob = torch.exp(-((xx - p0[0]) ** 2 + (yy - p0[1]) ** 2) / 18.0)
    img = blob.expand(3, h, w).clone()
    depth = torch.where(blob > 0.5, 1200.0, 0.0).to(dtype)[None]
    pts = torch.stack([p0, torch.tensor([50.0, 50.0], dtype=dtype)])
    r, d, p = pos.warp_crop(img, depth, pts, torch.tensor([60.0, 45.0]), factor, 64, angle)
    assert r.shape == (3, 64, 64) and d.shape == (1, 64, 64)
    oy, ox = torch.meshgrid(torch.arange(64, dtype=dtype), torch.arange(64, dtype=dtype), indexing="ij")
    m = r[0]
    cx, cy = float((m * ox).sum() / m.sum()), float((m * oy).sum() / m.sum())
    assert abs(cx - float(p[0, 0])) < 0.1 and abs(cy - float(p[0, 1])) < 0.1
    # the crop centre maps to the output centre
    _, _, c = pos.warp_crop(img, None, torch.tensor([[60.0, 45.0]], dtype=dtype), torch.tensor([60.0, 45.0]), factor, 64, angle)
    torch.testing.assert_close(c, torch.tensor([[31.5, 31.5]], dtype=dtype))
    # depth is averaged over readings only: a constant reading stays that reading (to
    # rounding), a pixel with no reading nearby stays 0, never a blend with the holes
    nz = d[d != 0]
    assert nz.numel() > 0
    torch.testing.assert_close(nz, torch.full_like(nz, 1200.0), rtol=1e-5, atol=0)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_occlude_lower_body_paints_a_box_over_the_legs(dtype):
    from dpm4d_torch.training.positives import occlude_lower_body

    g = torch.Generator().manual_seed(0)
    rgb = torch.randint(0, 256, (3, 60, 50), generator=g, dtype=torch.uint8)
    depth = torch.full((1, 60, 50), 2500.0, dtype=dtype)
    pts = torch.tensor([[25.0, 5.0], [20.0, 20.0], [30.0, 20.0], [18.0, 52.0], [33.0, 54.0]], dtype=dtype)
    r1, d1 = occlude_lower_body(rgb, depth, pts, torch.Generator().manual_seed(3), top=(0.6, 0.6), margin=(0.1, 0.1))
    r2, d2 = occlude_lower_body(rgb, depth, pts, torch.Generator().manual_seed(3), top=(0.6, 0.6), margin=(0.1, 0.1))
    assert torch.equal(r1, r2) and torch.equal(d1, d2)  # the generator decides everything
    assert r1.dtype == torch.uint8 and d1.dtype == dtype and rgb[0, 0, 0] == r1[0, 0, 0] and depth.eq(2500).all()
    hole = d1[0] == 0
    ys, xs = hole.nonzero(as_tuple=True)
    # top at 5 + 0.6 * 49 = 34.4; sides: the feet (x 18..33) widened by 0.1 * 49 = 4.9 px
    assert int(ys.min()) == 34 and int(ys.max()) == 59 and int(xs.min()) == 13 and int(xs.max()) == 38
    assert int(hole.sum()) == (59 - 34 + 1) * (38 - 13 + 1)  # a full rectangle, nothing else
    assert not torch.equal(r1[:, hole], rgb[:, hole]) and torch.equal(r1[:, ~hole], rgb[:, ~hole])
    assert bool(hole[52, 18]) and bool(hole[54, 33])  # the feet are behind it
    rgb_only, none = occlude_lower_body(rgb, None, pts, torch.Generator().manual_seed(3))
    assert none is None and rgb_only.shape == rgb.shape
    with pytest.raises(ValueError, match="top"):
        occlude_lower_body(rgb, depth, pts, g, top=(0.8, 0.5))
