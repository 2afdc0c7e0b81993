"""Fixtures of the feature tests: the oracle image im0110 as a tensor."""

from __future__ import annotations

import numpy as np
import pytest
import torch


@pytest.fixture(scope="session")
def im0110(oracle: dict) -> torch.Tensor:
    """im0110 from the oracle .mat as a ``(1, 3, 224, 172)`` float64 tensor, values 0..255."""
    return torch.from_numpy(np.asarray(oracle["image"], dtype=np.float64)).permute(2, 0, 1)[None].contiguous()


def hwc(x: torch.Tensor) -> np.ndarray:
    """``(1, C, H, W)`` tensor -> ``(H, W, C)`` float64 numpy array."""
    return x[0].permute(1, 2, 0).double().numpy()


@pytest.fixture(scope="session")
def to_hwc():
    return hwc
