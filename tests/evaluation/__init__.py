"""Tests of dpm4d_torch.evaluation (a package, so that test module names stay unique)."""
