import numpy as np

from dpm4d_torch.geometry.camera import cad60_perspective
from dpm4d_torch.segmentation.scenes import render_person_scene


def test_deterministic_and_consistent():
    a, b = render_person_scene(3), render_person_scene(3)
    assert np.array_equal(a.depth, b.depth) and np.array_equal(a.mask, b.mask)
    assert a.depth.shape == (240, 320) and a.mask.dtype == bool
    # the person is in front of everything around it and roughly person-sized
    cam = cad60_perspective()
    z = np.median(a.clean_depth[a.mask])
    area_m2 = a.mask.sum() * z * z / (cam.fx * cam.fy) / 1e6
    assert 0.2 < area_m2 < 1.5
    assert 1500 < z < 3600
    # holes: shadow / speckles present, depth is integer mm
    assert 0.005 < (a.depth == 0).mean() < 0.2
    assert np.array_equal(a.depth, np.round(a.depth))


def test_clean_depth_is_exact_floor_geometry():
    sc = render_person_scene(0, holes=False, noise=0.0)
    assert np.array_equal(sc.depth[sc.clean_depth > 0], np.round(sc.clean_depth[sc.clean_depth > 0]))
    # bottom row hits the floor: depth increases towards the horizon (rows going up)
    col = sc.clean_depth[200:, 5]
    assert (np.diff(col) < 0).all()


def test_empty_room():
    sc = render_person_scene(1, person=False)
    assert not sc.mask.any() and (sc.depth > 0).mean() > 0.9
