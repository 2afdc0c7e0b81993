"""The C kernels of the lifting step (kinematics/native) == its tensor code (to rounding)."""

from __future__ import annotations

import pytest
import torch

from dpm4d_torch.benchmarks.kinematics import synthetic_scene
from dpm4d_torch.kinematics import lifting as L
from dpm4d_torch.kinematics import native

pytestmark = pytest.mark.skipif(not native.native_enabled() or native._lib() is None,
                                reason="C lifting kernel off or not buildable")

DTYPES = [torch.float32, torch.float64]
#: exp (C library vs torch's vectorised one) and the norm's summation may differ in the last bits
TOL = {torch.float32: 2e-5, torch.float64: 1e-12}


def _both(fn):
    native.use_native(True)
    try:
        a = fn()
    finally:
        native.use_native(False)
    try:
        b = fn()
    finally:
        native.use_native(None)
    return a, b


@pytest.fixture(scope="module")
def scene():
    return synthetic_scene(3, seed=3)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("with_mask", [False, True])
@pytest.mark.parametrize("with_hidden", [False, True])
def test_sphere_cost_matches_tensor_code(scene, dtype, with_mask, with_hidden):
    g = torch.Generator().manual_seed(0)
    c = (scene.joints_3d[:, None] + torch.randn(3, 40, 15, 3, generator=g, dtype=torch.float64) * 80).to(dtype)
    c[0, 0, 0] = float("nan")  # not finite: 0
    c[1, 0, 1, 2] = -5.0  # behind the camera: hole
    c[2, 0, 2, 0] = 1e5  # off the image: hole
    r = (torch.rand(3, 40, 15, generator=g, dtype=torch.float64) * 60 + 10).to(dtype)
    d = scene.depth.to(dtype)
    mask = None
    if with_mask:
        mask = d > 0
        mask[..., :150] = False  # background over part of the person
    hidden = torch.rand(3, 40, 15, generator=g) > 0.7 if with_hidden else None
    st = L.LiftingSettings(occluded_free=5.0)
    a, b = _both(lambda: L._sphere_cost(c, r, d, scene.camera, mask, st, hidden))
    assert a.dtype == b.dtype == dtype and a.shape == b.shape == (3, 40, 15)
    torch.testing.assert_close(a, b, rtol=0, atol=TOL[dtype] * 10)
    # every branch is exercised: holes, rewards, free space, occlusion (and background)
    assert bool((b == st.hole_cost).any()) and bool((b < 0).any()) and bool((b > st.hole_cost).any())
    assert float(b[0, 0, 0]) == 0.0 and float(a[0, 0, 0]) == 0.0


@pytest.mark.parametrize("dtype", DTYPES)
def test_penetration_matches_tensor_code(dtype):
    g = torch.Generator().manual_seed(1)
    c = (torch.randn(2, 30, 10, 3, generator=g, dtype=torch.float64) * 150).to(dtype)
    r = (torch.rand(2, 30, 10, generator=g, dtype=torch.float64) * 50 + 20).to(dtype)
    tc = (torch.randn(2, 20, 3, generator=g, dtype=torch.float64) * 150).to(dtype)
    tr = (torch.rand(2, 20, generator=g, dtype=torch.float64) * 50 + 60).to(dtype)
    c[:, :10] += 2000.0  # a third of the candidates far from the torso: no penetration
    a, b = _both(lambda: L._penetration(c, r, tc, tr, 20.0))
    assert a.shape == b.shape == (2, 30)
    assert bool((b > 0).any()) and bool((b == 0).any())
    torch.testing.assert_close(a, b, rtol=0, atol=TOL[dtype] * 10)


def test_lift_pose_same_choice_with_and_without_kernel(scene):
    """The whole search picks the same candidates with the kernels as with the tensor code."""
    j2 = scene.joints_2d.clone()
    j2[:, scene.body.limb_joints[:, 1]] = float("nan")
    a, b = _both(lambda: L.lift_pose(j2, scene.depth, scene.camera, scene.body, spec=scene.spec))
    torch.testing.assert_close(a.joints_3d, b.joints_3d, rtol=0, atol=1e-9, equal_nan=True)
    assert a.reasons == b.reasons


def test_gradients_go_through_the_tensor_code(scene):
    """The kernels have no backward: a centre needing a gradient takes the tensor code, which
    gives it one (and the same values)."""
    c = scene.joints_3d[:, None, :, :].clone().requires_grad_(True)  # (3, 1, 15, 3)
    r = torch.full(c.shape[:3], 40.0, dtype=c.dtype)
    st = L.LiftingSettings()
    cost = L._sphere_cost(c, r, scene.depth, scene.camera, None, st)
    cost.sum().backward()
    assert c.grad is not None and bool(torch.isfinite(c.grad).all()) and bool((c.grad != 0).any())
    with torch.no_grad():
        torch.testing.assert_close(L._sphere_cost(c, r, scene.depth, scene.camera, None, st), cost.detach(),
                                   rtol=0, atol=TOL[c.dtype] * 10)
