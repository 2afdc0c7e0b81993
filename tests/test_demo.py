"""python -m dpm4d_torch.demo writes under the current folder and runs the eval app as a module."""

from __future__ import annotations

import subprocess
import sys

from dpm4d_torch import demo


def test_demo_writes_under_the_current_folder(tmp_path, monkeypatch):
    """With every stage unavailable the demo still writes its summary, in ./outputs/demo."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(demo, "_missing", lambda needs: [f"{m}" for m, _ in needs])
    assert demo.main([]) == 0
    text = (tmp_path / "outputs" / "demo" / "demo.md").read_text()
    assert "Stages skipped" in text and "dpm4d_torch.apps.eval" in text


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
