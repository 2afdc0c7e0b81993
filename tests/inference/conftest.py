"""Fixtures of the inference tests."""

from __future__ import annotations

import pytest


@pytest.fixture(params=["native", "tensor"])
def dt_backend(request, monkeypatch):
    """Runs a test on both paths of message passing's inner loops: the C kernel and the
    tensor code (modules opt in with ``pytestmark = pytest.mark.usefixtures("dt_backend")``)."""
    from dpm4d_torch.inference import native

    monkeypatch.setitem(native._state, "enabled", request.param == "native")
    if request.param == "native" and not native.native_enabled():
        pytest.skip("the C window kernel is unavailable here (no compiler)")
    return request.param
