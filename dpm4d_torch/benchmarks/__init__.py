"""Benchmark modules, one per subject; run through :mod:`dpm4d_torch.bench`."""
