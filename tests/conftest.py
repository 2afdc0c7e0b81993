"""Shared test fixtures: the reference data in ../shared (skipped with a reason where absent)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from dpm4d_torch.paths import pose_release_dir, shared_dir

# The suite never pays for torch.compile (tens of seconds in every process, eval.py
# subprocesses included) whatever the caller's environment says: message passing runs the C
# kernel (inference/native, the default; tests/inference/test_native.py checks it against the
# tensor code, and test_distance_transform / test_message_passing run on both) or, where it
# cannot be built, the eager loops; tests/inference/test_kernels.py checks the compiled ones.
os.environ["DPM4D_COMPILE"] = "0"


#: The devices the device-parametrised tests run on: CPU always, CUDA where there is one (the
#: CUDA cases run the tensor code, the C kernels being CPU only) and skipped with the reason here.
CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device here (torch.cuda.is_available() is False)")
DEVICES = ["cpu", pytest.param("cuda", marks=CUDA)]


@pytest.fixture(params=DEVICES)
def device(request) -> torch.device:
    """Each test taking ``device`` runs once per entry of :data:`DEVICES`."""
    return torch.device(request.param)


@pytest.fixture(scope="session")
def shared() -> Path:
    p = shared_dir()
    if p is None:
        pytest.skip("../shared (reference data) is absent beside the repository root")
    return p


@pytest.fixture(scope="session")
def pose_release() -> Path:
    p = pose_release_dir()
    if p is None:
        pytest.skip("../shared/refdata/pose-release is absent")
    return p


@pytest.fixture(scope="session")
def oracle(pose_release: Path) -> dict:
    """The reference's intermediate arrays for im0110 with the v1.4 PARSE model."""
    import scipy.io as sio

    f = pose_release / "oracle" / "im0110_v14_PARSE.mat"
    if not f.is_file():
        pytest.skip(f"oracle file {f} is absent")
    return sio.loadmat(str(f), mat_dtype=True, squeeze_me=True, struct_as_record=False)


@pytest.fixture(scope="module")
def one_thread():
    """One torch thread for a test module of image-sized element-wise kernels (on 2 cores,
    two threads thrash when anything else runs); restored afterwards."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


@pytest.fixture(scope="session")
def whole_person_config():
    """The synthetic generator's settings with every person standing, wholly in view at
    2.3-3.6 m: no close (truncated) person, no counter, no seated activity (its chair), and the
    camera heights and tilts the generator used before its defaults widened; tests whose
    targets assume a whole standing person use it (read-only)."""
    from dpm4d_torch.data import synthetic as sy

    cfg = sy.load_generator_config()
    cfg["generator"]["scene"].update(close=0.0, counter=0.0, camera_height=[850, 1250], camera_pitch=[-2, 2])
    acts = cfg["generator"]["activities"]
    cfg["generator"]["activities"] = {k: v for k, v in acts.items() if not (isinstance(v, dict) and v.get("seat"))}
    return cfg


@pytest.fixture(scope="session")
def wheel(tmp_path_factory) -> Path:
    """The package's wheel, built from a copy of the sources (pip, no build isolation, no
    dependencies fetched: setup.py's configs copy and C kernels included); skipped where this
    Python cannot build wheels."""
    import shutil
    import subprocess
    import sys

    from dpm4d_torch.paths import REPO_ROOT

    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for f in ("pyproject.toml", "README.md", "setup.py", "MANIFEST.in"):
        shutil.copy(REPO_ROOT / f, src / f)
    skip = shutil.ignore_patterns("__pycache__", "*.so", "*.o", "build", "*.egg-info")
    for d in ("dpm4d_torch", "configs"):
        shutil.copytree(REPO_ROOT / d, src / d, ignore=skip)
    p = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", ".",
                        "-w", str(tmp / "dist")], cwd=src, capture_output=True, text=True, timeout=300)
    if p.returncode != 0 and "No module named" in p.stderr:
        pytest.skip(f"cannot build a wheel here: {p.stderr.strip().splitlines()[-1]}")
    assert p.returncode == 0, p.stderr[-3000:]
    (whl,) = (tmp / "dist").glob("dpm4d_torch-*.whl")
    return whl


@pytest.fixture(scope="session")
def small_cad60(tmp_path_factory) -> Path:
    """Two synthetic frames shrunk to 80 x 60 (camera scaled alike), written in CAD-60 layout
    (subject 4), so that a real estimator runs through an evaluation in a second."""
    import cv2

    from dpm4d_torch.data import synthetic as S
    from dpm4d_torch.data.cad60 import CAD60Writer
    from dpm4d_torch.geometry.camera import CameraRig

    cfg = S.load_generator_config()
    rig = S.make_rig(config=cfg)
    small = CameraRig(rig.rgb.resized(80, 60), rig.depth.resized(80, 60))
    root = tmp_path_factory.mktemp("small")
    w = CAD60Writer(root, rig=small)
    vid = S.generate_video(S.make_subject(4, 0, cfg), list(cfg["generator"]["activities"])[0], 2,
                           torch.Generator().manual_seed(0), rig, cfg)
    for n in range(2):
        rgb = cv2.resize(vid.rgb[n].permute(1, 2, 0).numpy(), (80, 60), interpolation=cv2.INTER_AREA)
        depth = cv2.resize(vid.depth[n, 0].numpy(), (80, 60), interpolation=cv2.INTER_NEAREST).astype("uint16")
        w.add_frame(4, "0000000004", vid.activity, n + 1, rgb, depth, vid.joints_3d[n].numpy(),
                    vid.orientations[n].numpy(), torch.ones(15).numpy())
    w.close()
    return root


@pytest.fixture(scope="session")
def random_dpm10(tmp_path_factory) -> Path:
    """A checkpoint of the 10-part RGB-D model with random templates (seeded): detections,
    not accuracy."""
    from dpm4d_torch.model import build_estimator, save_checkpoint

    est = build_estimator("dpm10", features="hog_rgbd")
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        est.mixture.filters.copy_(torch.randn(est.mixture.filters.shape, generator=g, dtype=est.mixture.filters.dtype) * 0.05)
    path = tmp_path_factory.mktemp("model") / "model.pt"
    save_checkpoint(path, est, {"note": "untrained, random templates (tests)"})
    return path
