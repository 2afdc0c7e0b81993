"""Tests of training.visualize: glyph stencils, HOG glyph pictures, the tree picture."""

import cv2
import numpy as np
import pytest
import torch

from dpm4d_torch.training import visualize as vis

DTYPES = [torch.float32, torch.float64]


@pytest.mark.parametrize("dtype", DTYPES)
def test_stencil_orientations(dtype):
    st = vis.glyph_stencils(21, dtype)
    assert st.shape == (9, 21, 21) and st.dtype == dtype
    # bin 0 (horizontal gradient) is a vertical bar through the centre column
    assert torch.equal(st[0][:, 10], torch.ones(21, dtype=dtype)) and float(st[0][:, 0].sum()) == 0
    # each segment's principal axis is along (-sin, cos) of its bin
    ys, xs = torch.meshgrid(torch.arange(21.0, dtype=torch.float64), torch.arange(21.0, dtype=torch.float64), indexing="ij")
    for o in range(9):
        m = st[o].double()
        pts = torch.stack([xs[m > 0.5] - 10, ys[m > 0.5] - 10], 1)
        cov = pts.T @ pts
        evals, evecs = torch.linalg.eigh(cov)
        axis = evecs[:, -1]
        t = np.radians(20 * o)
        assert abs(float(axis @ torch.tensor([-np.sin(t), np.cos(t)], dtype=torch.float64))) > 0.99


@pytest.mark.parametrize("dtype", DTYPES)
def test_hog_glyphs_places_weight_in_its_cell(dtype):
    w = torch.zeros(9, 2, 3, dtype=dtype)
    w[0, 1, 2] = 2.0
    w[3, 0, 0] = -5.0  # negative weights are not drawn
    img = vis.hog_glyphs(w, 10)
    assert img.shape == (20, 30)
    assert float(img[:10].sum()) == 0 and float(img[10:, :20].sum()) == 0
    torch.testing.assert_close(img[10:, 20:], 2 * vis.glyph_stencils(10, dtype)[0])


@pytest.mark.parametrize("dtype", DTYPES)
def test_templates_picture_layout_rgb_and_depth(dtype):
    f = torch.zeros(3, 2, 64, 5, 5, dtype=dtype)
    f[1, 0, 18] = 1.0       # part 1 type 0: rgb bin 0
    f[2, 1, 32 + 22] = 1.0  # part 2 type 1: depth bin 4
    pic = vis.templates_picture(f, {"rgb": (0, 32), "depth": (32, 64)}, bs=4, gap=2)
    th, tw = 20, 41
    assert pic.shape == (2 * th + 2, 3 * tw + 4)
    tile = lambda p, t: pic[t * (th + 2): t * (th + 2) + th, p * (tw + 2): p * (tw + 2) + tw]
    assert float(tile(1, 0)[:, :20].max()) == 1.0 and float(tile(1, 0)[:, 21:].max()) == 0.0
    assert float(tile(2, 1)[:, 21:].max()) == 1.0 and float(tile(2, 1)[:, :20].max()) == 0.0
    assert float(tile(0, 0).max()) == 1.0  # only the gap column
    with pytest.raises(ValueError, match="groups"):
        vis.templates_picture(f, {"rgb": (0, 99)})


def test_tree_layout_and_picture(tmp_path):
    parents = [-1, 0, 1, 0]
    anchors = torch.tensor([[0.0, 0.0], [0.0, 4.0], [2.0, 3.0], [-3.0, 1.0]])
    pos = vis.tree_layout(parents, anchors)
    assert pos.tolist() == [[3.0, 0.0], [3.0, 4.0], [5.0, 7.0], [0.0, 1.0]]
    f = torch.rand(4, 32, 5, 5, generator=torch.Generator().manual_seed(0))
    pic = vis.tree_picture(parents, anchors, f, {"rgb": (0, 32)}, bs=6)
    assert pic.dtype == np.uint8 and pic.shape == ((7 + 5) * 6, (5 + 5) * 6, 3)
    # a red line joins root centre and part 1 centre
    assert pic[(0 + 5 * 6 // 2 + 4 * 6 // 2), 3 * 6 + 15, 0] == 255
    out = vis.save_image(tmp_path / "tree.png", pic)
    back = cv2.imread(str(out))[..., ::-1]
    assert np.array_equal(back, pic)
    assert [p.name for p in tmp_path.iterdir()] == ["tree.png"]
