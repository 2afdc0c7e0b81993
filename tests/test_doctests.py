"""The runnable examples in the package's docstrings run and give what they show.

Every module whose docstrings hold an example (``>>>``) is imported and its examples run
with :mod:`doctest` (``make test`` runs this file with the rest; it takes a few seconds).
Examples that need the shared reference data are marked ``# doctest: +SKIP``.
"""

from __future__ import annotations

import doctest
import importlib

import pytest

from dpm4d_torch.paths import REPO_ROOT

PACKAGE = REPO_ROOT / "dpm4d_torch"


def _modules_with_examples() -> list[str]:
    out = []
    for p in sorted(PACKAGE.rglob("*.py")):
        if p.name == "__main__.py" or ">>> " not in p.read_text():
            continue
        parts = list(p.relative_to(REPO_ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out.append(".".join(parts))
    return out


MODULES = _modules_with_examples()


def test_the_domains_main_functions_have_examples():
    """One runnable example at least in each domain (and its examples are collected here)."""
    domains = {m.split(".")[1] for m in MODULES}
    for d in ("data", "evaluation", "features", "geometry", "inference", "kinematics", "model", "segmentation",
              "training"):
        assert d in domains, f"dpm4d_torch.{d}: no runnable example in its docstrings"


@pytest.mark.parametrize("name", MODULES)
def test_examples(name):
    mod = importlib.import_module(name)
    res = doctest.testmod(mod, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE, verbose=False)
    assert res.failed == 0, f"{name}: {res.failed} of {res.attempted} examples failed (output above)"
