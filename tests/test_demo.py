"""python -m dpm4d_torch.demo writes under the current folder and runs the eval app as a module."""

from __future__ import annotations

import subprocess
import sys

from dpm4d_torch import demo


def test_demo_refuses_a_package_without_its_stages(tmp_path, monkeypatch, capsys):
    """A stage whose module or function is missing stops the demo before any work (exit 2),
    named on stderr and in ./outputs/demo/demo.md (under the current folder)."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(demo, "_missing", lambda needs: [f"{m}" for m, _ in needs])
    assert demo.main([]) == 2
    text = (tmp_path / "outputs" / "demo" / "demo.md").read_text()
    assert "lacks" in text and "dpm4d_torch.apps.eval" in text
    assert "error: evaluate" in capsys.readouterr().err
    assert not (tmp_path / "outputs" / "demo" / "run").exists()


def test_every_stage_of_the_demo_is_in_the_package():
    """What each stage names exists (a moved function made the demo skip its evaluation)."""
    assert {name: demo._missing(needs) for name, needs in demo.STAGE_NEEDS.items()} == {n: [] for n in demo.STAGE_NEEDS}


def test_demo_runs_the_eval_app_in_the_current_folder(tmp_path, monkeypatch):
    seen = {}

    def fake_run(cmd, **kw):
        seen.update(cmd=cmd, **kw)
        kw["stdout"].write("ok\n")
        return subprocess.CompletedProcess(cmd, 0)

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(demo.subprocess, "run", fake_run)
    demo._cli("dpm4d_torch.apps.eval", ["+experiment=demo"], tmp_path / "logs" / "eval.log")
    assert seen["cmd"] == [sys.executable, "-m", "dpm4d_torch.apps.eval", "+experiment=demo"]
    assert seen.get("cwd") is None  # the caller's folder, a clone or not
    assert (tmp_path / "logs" / "eval.log").read_text() == "ok\n"
