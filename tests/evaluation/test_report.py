"""Tests of dpm4d_torch.evaluation.report: the paper-layout table round trip, report folders."""

from __future__ import annotations

import json
import math

import pytest
import torch

from dpm4d_torch.evaluation import plots as P
from dpm4d_torch.evaluation import report as R
from dpm4d_torch.evaluation.metrics import group_joints

# The paper's Table 3 (CAD-60), as printed.
TABLE3 = {
    "DPM": {
        "APK": {"head": 47.42, "shoulder": 66.69, "wrist": 22.95, "hip": 45.98, "ankle": 47.10, "mean": 46.02},
        "PCK": {"head": 62.00, "shoulder": 70.50, "wrist": 39.00, "hip": 60.00, "ankle": 57.50, "mean": 57.80},
        "error": {"head": 17.35, "shoulder": 14.10, "wrist": 35.89, "hip": 7.06, "ankle": 19.57, "mean": 18.79},
    },
    "P. Method": {
        "APK": {"head": 91.23, "shoulder": 87.06, "wrist": 51.63, "hip": 86.21, "ankle": 82.01, "mean": 79.63},
        "PCK": {"head": 92.80, "shoulder": 90.00, "wrist": 66.00, "hip": 89.00, "ankle": 90.00, "mean": 85.56},
        "error": {"head": 8.81, "shoulder": 7.53, "wrist": 19.25, "hip": 6.05, "ankle": 9.25, "mean": 10.17},
    },
}


def test_layout():
    md = R.paper_table(TABLE3)
    lines = md.splitlines()
    assert lines[0] == "| Model | keypoint | head | shoulder | wrist | hip | ankle | mean |"
    assert lines[2] == "| DPM | APK | 47.42 | 66.69 | 22.95 | 45.98 | 47.10 | 46.02 |"
    assert lines[3].startswith("|  | PCK | 62.00 |")
    assert lines[5].startswith("| P. Method | APK | 91.23")
    assert len(lines) == 2 + 6


def test_round_trip():
    back, extra = R.parse_paper_table("# title\n\nsome text\n\n" + R.paper_table(TABLE3) + "\n\nafter\n")
    assert back == TABLE3 and extra == {}


def test_round_trip_extra_nan_and_pipes():
    tables = {
        "1": {"APK": {"head": 100.0, "shoulder": None, "wrist": float("nan")}, "error": {"head": 4.22}},
        "a|b": {"PCK": {"head": 0.5}},
    }
    extra = {"1": {"B. training": "no", "B. testing": "no"}, "a|b": {"B. training": "yes", "B. testing": "yes"}}
    md = R.paper_table(tables, extra_columns=extra)
    assert md.splitlines()[0] == "| Model | B. training | B. testing | keypoint | head | shoulder | wrist | hip | ankle | mean |"
    back, ex = R.parse_paper_table(md)
    assert ex == extra
    assert back["1"]["APK"] == {"head": 100.0, "shoulder": None, "wrist": None, "hip": None, "ankle": None, "mean": None}
    assert back["1"]["error"]["head"] == 4.22 and back["a|b"]["PCK"]["head"] == 0.5
    assert list(back["1"]) == ["APK", "error"]


def test_from_metrics():
    # per-joint values -> group_joints -> table -> parse: the numbers at 2 decimals
    v = torch.linspace(40, 96, 15, dtype=torch.float64)
    g = group_joints(v)
    md = R.paper_table({"m": {"PCK": g}}, digits=4)
    back, _ = R.parse_paper_table(md)
    for c in R.PAPER_COLUMNS:
        assert back["m"]["PCK"][c] == pytest.approx(g[c], abs=5e-5)


def test_parse_errors():
    with pytest.raises(ValueError, match="no table"):
        R.parse_paper_table("nothing here")
    md = R.paper_table(TABLE3).replace("| 47.42 |", "| x |")
    with pytest.raises(ValueError, match="line 3"):
        R.parse_paper_table(md)
    with pytest.raises(ValueError, match="tables"):
        R.paper_table({})


def test_write_report(tmp_path):
    fig = P.plot_bars({m: {c: t["PCK"][c] for c in R.PAPER_COLUMNS} for m, t in TABLE3.items()}, size=(400, 200))
    out = tmp_path / "rep"
    R.write_report(out, TABLE3, title="Table 3", notes=["alpha 0.1"], figures={"bars.png": fig, "raw.png": P.figure_png(fig)},
                   metrics={"x": float("nan")})
    names = sorted(p.name for p in out.iterdir())
    assert names == ["bars.png", "metrics.json", "raw.png", "report.md", "tables.json"]
    md = (out / "report.md").read_text()
    assert md.startswith("# Table 3\n") and "![bars.png](bars.png)" in md and "- alpha 0.1" in md
    assert R.parse_paper_table(md)[0] == TABLE3
    assert json.loads((out / "tables.json").read_text())["tables"] == TABLE3
    assert json.loads((out / "metrics.json").read_text()) == {"x": None}
    assert (out / "bars.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # rewriting replaces the folder as a whole; nothing staged is left beside it
    R.write_report(out, {"DPM": TABLE3["DPM"]}, title="again")
    assert sorted(p.name for p in out.iterdir()) == ["report.md", "tables.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]
    with pytest.raises(ValueError, match="figures"):
        R.write_report(out, TABLE3, figures={"../x.png": b""})
    assert (out / "report.md").read_text().startswith("# again")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]
