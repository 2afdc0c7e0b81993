"""The C feature kernel (features/native) == the tensor code, bit for bit."""

from __future__ import annotations

import pytest
import torch

from dpm4d_torch.features import native
from dpm4d_torch.features import resample as rs
from dpm4d_torch.features.backbone import HogBackbone, HogRGBDBackbone
from dpm4d_torch.features.pyramid import feature_pyramid

pytestmark = pytest.mark.skipif(not native.native_enabled() or native._lib() is None,
                                reason="C feature kernel off or not buildable")


@pytest.fixture
def tensor_code():
    """Runs the body with the C kernel off, then back to the default."""
    native.use_native(False)
    yield
    native.use_native(None)


def _off(fn):
    native.use_native(False)
    try:
        return fn()
    finally:
        native.use_native(None)


@pytest.mark.parametrize("size,scale", [((37, 53), 0.87), ((240, 320), 0.5743), ((31, 29), 0.33), ((16, 50), 0.999)])
def test_resize_and_reduce_equal_tensor_code(size, scale):
    g = torch.Generator().manual_seed(31)
    x = torch.rand(2, 3, *size, generator=g, dtype=torch.float64) * 255
    x[:, :, 3:7] = 0.0  # zeros and a flat band
    x[0, 1, 10:] = -0.0
    for fn in (lambda t: rs._resize(t, scale), rs._reduce):
        got, want = fn(x), _off(lambda: fn(x))
        assert torch.equal(got, want) and torch.equal(torch.signbit(got), torch.signbit(want))
    # into a strided slot of a wider canvas (the pyramid's case), and from one
    h, w = rs.resize_size(*size, scale)
    canvas = torch.zeros(2, 5, h + 9, w + 11, dtype=torch.float64)
    slot = canvas[:, 1:4, 3 : 3 + h, 5 : 5 + w]
    rs._resize(x, scale, out=slot)
    assert torch.equal(slot, _off(lambda: rs._resize(x, scale)))
    assert float(canvas[:, 0].abs().max()) == 0.0 and float(canvas[:, 4].abs().max()) == 0.0
    if min(h, w) >= 5:
        assert torch.equal(rs._reduce(slot), _off(lambda: rs._reduce(slot.contiguous())))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("size", [(240, 320), (97, 131), (40, 41)])
def test_pyramids_equal_tensor_code(dtype, size):
    """Ties (equal channels, flat regions, vertical gradients), holes, tiny values, batch of 2."""
    g = torch.Generator().manual_seed(32)
    rgb = torch.randint(0, 256, (2, 3, *size), generator=g).to(torch.float64)
    rgb[:, 1, 5:15] = rgb[:, 0, 5:15]  # R = G: exact ties of the channel choice
    rgb[:, :, 20:30] = rgb[:, :, 20:21]  # flat columns: vertical gradients, bin ties
    rgb[:, :, :, 7:9] = 128.0
    rgb[1] = rgb[1] * 1e-150 + torch.rand(3, *size, generator=g, dtype=torch.float64) * 1e-160  # tiny
    depth = (torch.rand(2, 1, *size, generator=g, dtype=torch.float64) * 3000 + 500).round()
    depth[torch.rand(depth.shape, generator=g) < 0.1] = 0
    depth[:, :, : size[0] // 3, -size[1] // 4 :] = 0  # a hole that outlives the fill
    rgb, depth = rgb.to(dtype), depth.to(dtype)
    for bb, dep in ((HogBackbone(4), None), (HogRGBDBackbone(4), depth)):
        got = feature_pyramid(bb, rgb, dep, interval=5, pad=3).levels
        want = _off(lambda: feature_pyramid(bb, rgb, dep, interval=5, pad=3).levels)
        assert len(got) == len(want)
        for a, b in zip(got, want):
            assert a.dtype == b.dtype and torch.equal(a, b)


@pytest.mark.parametrize("batch", [1, 2, 3])  # the kernel runs two batch rows side by side: pairs and a last one
def test_votes_equal_tensor_code(tensor_code, batch):
    from dpm4d_torch.features import atlas

    lay = atlas.make_layout(((40, 52), (35, 45), (22, 30), (17, 23), (15, 14)), 4)
    ch, cw = lay.canvas
    g = torch.Generator().manual_seed(33)
    obin = torch.randint(0, 18, (batch, ch - 2, cw - 2), generator=g).to(torch.uint8)
    obin[:, 10:20, 10:40] = 3  # runs of one bin: long chains of additions into the same cells
    for dtype in (torch.float32, torch.float64):
        mag = torch.rand(batch, ch - 2, cw - 2, generator=g, dtype=dtype) * 100
        groups = 1 if batch % 2 else 2
        want = atlas._votes_and_features(obin.clone(), mag.clone(), lay, dtype, (3, 3), groups)
        native.use_native(True)
        got = atlas._votes_and_features(obin.clone(), mag.clone(), lay, dtype, (3, 3), groups)
        native.use_native(False)
        assert all(torch.equal(a, b) for a, b in zip(got, want))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("threads", [1, 2])
def test_normalise_equals_tensor_code(dtype, threads):
    """The C block normalisation == the tensor code, bit for bit: planes whose orientation sums
    torch adds sequentially, 4-way interleaved (the last columns; all of them below 4 vectors)
    or both; sparse, saturated (clamped) and tiny histograms; one and two torch threads."""
    from dpm4d_torch.features import atlas

    g = torch.Generator().manual_seed(36)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        for B, hc, wc in [(2, 64, 357), (1, 70, 90), (2, 5, 5), (3, 4, 9), (1, 3, 4), (2, 7, 300), (1, 18, 19)]:
            for scale in (300.0, 1e-3):
                hist = (torch.rand(B, 18, hc, wc, generator=g, dtype=torch.float64) ** 4 * scale).to(dtype)
                hist[torch.rand(hist.shape, generator=g) < 0.3] = 0.0
                got = torch.full((B, 32, hc - 2, wc - 2), float("nan"), dtype=dtype)
                assert native.normalise(hist, got, atlas._EPS)
                want = _off(lambda: atlas.normalise(hist))
                assert torch.equal(got, want), (B, hc, wc, scale)
                assert torch.equal(atlas.normalise(hist), want)
    finally:
        torch.set_num_threads(before)
    assert atlas._native_normalise_agrees(dtype) and atlas._NORMALISE_AGREES[dtype] is True
    # a single output cell sums contiguously (another order): the tensor code's
    assert not native.normalise(torch.rand(1, 18, 3, 3, dtype=dtype), torch.empty(1, 32, 1, 1, dtype=dtype), 1e-4)


def test_normalise_probe_guards_the_sum_order(monkeypatch):
    """A kernel whose sums would not follow torch's order (here: a wrong vector width) fails the
    once-per-process probe: a warning, and the tensor code from then on."""
    from dpm4d_torch.features import atlas

    monkeypatch.setattr(atlas, "_NORMALISE_AGREES", {})
    monkeypatch.setattr(native, "_torch_lanes", lambda dtype: 64 // torch.empty((), dtype=dtype).element_size())
    with pytest.warns(RuntimeWarning, match="does not reproduce"):
        assert not atlas._native_normalise_agrees(torch.float32)
    hist = torch.rand(1, 18, 7, 40)
    assert torch.equal(atlas.normalise(hist), _off(lambda: atlas.normalise(hist)))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("pad,groups", [(None, 1), (None, 2), ((3, 2), 1), ((3, 2), 2), ((0, 0), 2)])
def test_level_features_equal_tensor_code(dtype, pad, groups):
    """native.features (each level's features straight into its padded map) == the tensor
    code's normalisation, crops and padding, bit for bit."""
    from dpm4d_torch.features import atlas

    lay = atlas.make_layout(((40, 52), (35, 45), (22, 30), (17, 23), (15, 14)), 4)
    chc, cwc = lay.canvas[0] // 4, lay.canvas[1] // 4
    g = torch.Generator().manual_seed(37)
    hist = (torch.rand(2, 18, chc, cwc, generator=g, dtype=torch.float64) ** 4 * 300).to(dtype)
    hist[torch.rand(hist.shape, generator=g) < 0.3] = 0.0
    flat = torch.cat([hist.reshape(-1), torch.zeros(cwc + 2, dtype=dtype)])
    got = atlas._features(flat, 2, lay, dtype, pad, groups)
    want = _off(lambda: atlas._features(flat, 2, lay, dtype, pad, groups))
    assert len(got) == len(want) == 5
    for a, b in zip(got, want):
        assert a.dtype == b.dtype and a.is_contiguous() and torch.equal(a, b)


def test_off_switch_and_grey():
    """use_native(False) takes the tensor code; grey (1-channel) HOG levels agree too."""
    from dpm4d_torch.features.hog import hog_levels

    native.use_native(False)
    assert not native.native_enabled()
    native.use_native(None)
    g = torch.Generator().manual_seed(34)
    ims = [torch.rand(1, 1, 33, 47, generator=g, dtype=torch.float64) * 255, torch.rand(1, 1, 20, 25, generator=g,
                                                                                      dtype=torch.float64) * 255]
    got = hog_levels(ims, 4, torch.float32)
    want = _off(lambda: hog_levels(ims, 4, torch.float32))
    assert all(torch.equal(a, b) for a, b in zip(got, want))


def test_band_kernel_equals_tensor_band():
    """Bins == the fast bins, float32 magnitudes == torch's float64 -> float32 sqrt (the tensor
    band kernel's), float64 squares == _gradients_sq's, over a wide range of magnitudes."""
    from dpm4d_torch.features.atlas import orientation_bins
    from dpm4d_torch.features.hog import Workspace, _gradients_sq

    g = torch.Generator().manual_seed(35)
    canvas = torch.rand(2, 3, 60, 90, generator=g, dtype=torch.float64) * 255
    canvas[:, :, :20] = canvas[:, :, :20].round()
    canvas[:, :, 20:40] *= 10.0 ** torch.randint(-150, 150, (2, 3, 20, 90), generator=g).double()
    gx, gy, m2 = (t.clone() for t in _gradients_sq(canvas, Workspace()))
    bins = torch.empty(2, 58, 88, dtype=torch.uint8)
    m2c = torch.empty(2, 58, 88, dtype=torch.float64)
    native.band_rgb(canvas, bins, m2c)
    assert torch.equal(m2c, m2) and torch.equal(bins.long(), orientation_bins(gx, gy))
    mag = torch.empty(2, 58, 88, dtype=torch.float32)
    native.band_rgb(canvas, bins, mag)
    want = torch.empty(2, 58, 88, dtype=torch.float32)
    torch.sqrt(m2, out=want)
    assert torch.equal(mag, want)


@pytest.mark.parametrize("frac,iterations,radius", [(0.05, 4, 2), (0.2, 2, 1), (0.1, 6, 3), (0.6, 4, 2), (0.0, 4, 2),
                                                    (1.0, 3, 2)])
@pytest.mark.parametrize("sparse", [1.0, -1.0])
def test_fill_equals_tensor_code(monkeypatch, frac, iterations, radius, sparse):
    """The C fill == the tensor code's dense and sparse rounds (holes that outlive them, none, all)."""
    import dpm4d_torch.features.depth as depth_mod

    g = torch.Generator().manual_seed(36)
    d = torch.rand(2, 1, 37, 45, generator=g, dtype=torch.float64) * 3000 + 400.37
    d[torch.rand(d.shape, generator=g) < frac] = 0
    d[1, :, :12, -15:] = 0
    monkeypatch.setattr(depth_mod, "_SPARSE_FILL", sparse)
    got = depth_mod.fill_holes(d, iterations, radius)
    want = _off(lambda: depth_mod.fill_holes(d, iterations, radius))
    assert torch.equal(got[0], want[0]) and torch.equal(got[1], want[1])


@pytest.mark.parametrize("iterations,radius", [(4, 2), (2, 3)])
def test_fill_of_a_masked_background_equals_tensor_code(iterations, radius):
    """A segmented frame: one valid blob, the rest missing (holes far from any reading take nothing)."""
    import dpm4d_torch.features.depth as depth_mod

    g = torch.Generator().manual_seed(37)
    d = torch.zeros(2, 1, 60, 80, dtype=torch.float64)
    d[0, :, 20:45, 30:41] = torch.rand(25, 11, generator=g, dtype=torch.float64) * 500 + 2000
    d[1, :, 0:9, 70:80] = 1234.0
    d[1, :, 50:53, 3:5] = 3000.5
    got = depth_mod.fill_holes(d, iterations, radius)
    want = _off(lambda: depth_mod.fill_holes(d, iterations, radius))
    assert torch.equal(got[0], want[0]) and torch.equal(got[1], want[1])
    assert 0 < int(got[1].sum()) < got[1].numel()  # some grew, some stay missing


def _fork_child(path, canvas):
    torch.set_num_threads(2)
    bins = torch.empty(canvas.shape[0], canvas.shape[2] - 2, canvas.shape[3] - 2, dtype=torch.uint8)
    mag = torch.empty(bins.shape, dtype=torch.float32)
    native.band_rgb(canvas, bins, mag)
    torch.save((bins, mag), path)


def test_threads_after_fork(tmp_path):
    """The kernel runs in a forked child (DataLoader workers, multiprocessing) with 2 torch
    threads set (it keeps no threads of its own that a fork would lose). The child calls only
    the kernel: torch's own OpenMP threads do not survive a fork with 2 threads."""
    import multiprocessing as mp

    g = torch.Generator().manual_seed(37)
    canvas = torch.rand(1, 3, 60, 80, generator=g, dtype=torch.float64) * 255
    bins = torch.empty(1, 58, 78, dtype=torch.uint8)
    mag = torch.empty(1, 58, 78, dtype=torch.float32)
    old = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        native.band_rgb(canvas, bins, mag)
        p = mp.get_context("fork").Process(target=_fork_child, args=(str(tmp_path / "p.pt"), canvas))
        p.start()
        p.join(timeout=60)
        if p.is_alive():
            p.kill()
        assert p.exitcode == 0, "the child hung or failed"
        got = torch.load(tmp_path / "p.pt", weights_only=True)
        assert torch.equal(got[0], bins) and torch.equal(got[1], mag)
    finally:
        torch.set_num_threads(old)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("rgbd", [False, True])
def test_kernel_equals_kornia_path(dtype, rgbd):
    """The C kernel's pyramid levels == kornia's spatial_gradient through the differentiable
    votes and normalisation (atlas.hog_graph), bit for bit."""
    from dpm4d_torch.features import atlas
    from dpm4d_torch.features.depth import _masked_gradients
    from dpm4d_torch.features.hog import gradients

    g = torch.Generator().manual_seed(38)
    lay = atlas.make_layout(((40, 52), (35, 45), (22, 30), (15, 14)), 4)
    rgb = torch.randint(0, 256, (2, 3, 40, 52), generator=g).to(torch.float64)
    rgb[:, 1, 5:15] = rgb[:, 0, 5:15]  # ties of the channel choice
    rgb[:, :, 20:30] = rgb[:, :, 20:21]  # flat rows
    dep = torch.rand(2, 1, 40, 52, generator=g, dtype=torch.float64) * 3000 + 400
    dep[dep < 900] = 0
    ims = [rgb, rs._resize(rgb, 0.87), rs._reduce(rgb), rs._reduce(rs._resize(rgb, 0.7))]
    deps = [dep, rs._resize(dep, 0.87), rs._reduce(dep), rs._reduce(rs._resize(dep, 0.7))]
    rgb_c = atlas.paste(ims, lay)
    dep_c = atlas.paste(deps, lay) if rgbd else None
    got = atlas.native_hog(rgb_c, dep_c, 0.25, lay, dtype, (2, 3), groups=2 if rgbd else 1)
    gx, gy = gradients(rgb_c)
    if rgbd:
        dx, dy = _masked_gradients(dep_c, 0.25)
        gx, gy = torch.cat([gx, dx]), torch.cat([gy, dy])
    want = atlas.hog_graph(gx, gy, lay, dtype, (2, 3), groups=2 if rgbd else 1)
    assert got is not None and len(got) == len(want) == 4
    for a, b in zip(got, want):
        assert a.dtype == b.dtype == dtype and torch.equal(a, b)
