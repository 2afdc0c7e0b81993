"""dpm4d_torch.paths.config_dir: the clone's configs/ first, the installed package's copy second."""

from __future__ import annotations

import importlib.resources

import pytest

from dpm4d_torch import paths


def test_a_clone_reads_its_own_configs():
    assert paths.config_dir() == paths.REPO_ROOT / "configs"
    assert (paths.config_dir() / "skeleton" / "dpm10.yaml").is_file()
    assert paths.CONFIG_DIR == paths.config_dir()  # the old name, resolved when asked


def _installed(tmp_path, monkeypatch, with_copy=True, stray_configs=False):
    """An installed layout: site-packages without pyproject.toml, the package's _configs."""
    site = tmp_path / "site-packages"
    pkg = site / "dpm4d_torch"
    pkg.mkdir(parents=True)
    if with_copy:
        (pkg / paths.PACKAGE_CONFIGS).mkdir()
        (pkg / paths.PACKAGE_CONFIGS / "eval.yaml").write_text("defaults: []\n")
    if stray_configs:  # another distribution's top-level configs/ folder
        (site / "configs").mkdir()
        (site / "configs" / "eval.yaml").write_text("x: 1\n")
    monkeypatch.setattr(paths, "REPO_ROOT", site)
    monkeypatch.setattr(importlib.resources, "files", lambda name: pkg if name == "dpm4d_torch" else None)
    return pkg


@pytest.mark.parametrize("stray", [False, True])
def test_an_installed_package_reads_the_wheels_copy(tmp_path, monkeypatch, stray):
    pkg = _installed(tmp_path, monkeypatch, stray_configs=stray)
    assert paths.config_dir() == pkg / "_configs"


def test_no_configs_anywhere_names_both_places(tmp_path, monkeypatch):
    _installed(tmp_path, monkeypatch, with_copy=False)
    with pytest.raises(FileNotFoundError, match=r"site-packages/configs.*site-packages/dpm4d_torch/_configs"):
        paths.config_dir()
    import dpm4d_torch.paths as again  # importing never fails

    assert again is paths
