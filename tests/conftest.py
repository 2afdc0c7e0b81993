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
