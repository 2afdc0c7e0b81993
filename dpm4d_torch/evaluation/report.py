"""The paper's results tables as markdown, and report folders written atomically.

Layout of Tables 1-3 of Martinez et al. (VISIGRAPP 2017): per model three rows, ``APK``,
``PCK`` (percent, at one ``alpha``) and ``error`` (mean joint distance, pixels), columns
``head, shoulder, wrist, hip, ankle, mean`` (``mean`` over the five, see
:func:`dpm4d_torch.evaluation.metrics.group_joints`). Table 1 adds columns before
``keypoint`` (``B. training``, ``B. testing``): ``extra_columns``.

:func:`paper_table` writes it, :func:`parse_paper_table` reads it back (same numbers at
the printed precision), :func:`write_report` writes a whole report folder (``report.md``,
``tables.json``, the figures) and swaps it in atomically.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Mapping, Sequence

from dpm4d_torch.io import atomic_replace_dir, atomic_write_bytes, atomic_write_text, dumps_json, make_temp_dir

__all__ = ["PAPER_COLUMNS", "KEYPOINT_ROWS", "paper_table", "parse_paper_table", "write_report"]

#: The value columns of the paper's tables.
PAPER_COLUMNS = ("head", "shoulder", "wrist", "hip", "ankle", "mean")
#: The rows per model, in the paper's order.
KEYPOINT_ROWS = ("APK", "PCK", "error")

Table = Mapping[str, Mapping[str, float | None]]


def _cell(text: object) -> str:
    s = str(text)
    if "\n" in s:
        raise ValueError(f"table cell {s!r}: newlines cannot be written in a markdown table")
    return s.replace("|", "\\|")


def _fmt(v: float | None, digits: int) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    return f"{float(v):.{digits}f}"


def paper_table(
    tables: Mapping[str, Table],
    columns: Sequence[str] = PAPER_COLUMNS,
    *,
    extra_columns: Mapping[str, Mapping[str, object]] | None = None,
    digits: int = 2,
) -> str:
    """A markdown table in the paper's layout.

    Args:
        tables: ``{model label: {"APK": {column: value}, "PCK": ..., "error": ...}}``;
            keypoint rows present are written in the order APK, PCK, error (others after,
            in their order); a missing or ``None``/NaN value is written ``n/a``.
        columns: value columns (default :data:`PAPER_COLUMNS`).
        extra_columns: ``{model label: {name: text}}`` columns written after ``Model``
            (Table 1's ``B. training`` / ``B. testing``), on the model's first row.
        digits: decimals.

    Returns:
        The markdown (no trailing newline). The model label and extra columns appear on a
        model's first row only, as in the paper.
    """
    if not tables:
        raise ValueError("tables: expected at least one model")
    extra_names: list[str] = []
    for ex in (extra_columns or {}).values():
        for k in ex:
            if k not in extra_names:
                extra_names.append(k)
    head = ["Model", *extra_names, "keypoint", *columns]
    lines = ["| " + " | ".join(_cell(h) for h in head) + " |", "|" + "---|" * len(head)]
    for model, table in tables.items():
        kps = [k for k in KEYPOINT_ROWS if k in table] + [k for k in table if k not in KEYPOINT_ROWS]
        if not kps:
            raise ValueError(f"tables[{model!r}]: no keypoint rows (expected some of {KEYPOINT_ROWS})")
        ex = (extra_columns or {}).get(model, {})
        for r, kp in enumerate(kps):
            first = [model, *(ex.get(n, "") for n in extra_names)] if r == 0 else [""] * (1 + len(extra_names))
            vals = [_fmt((table[kp] or {}).get(c), digits) for c in columns]
            lines.append("| " + " | ".join(_cell(x) for x in [*first, kp, *vals]) + " |")
    return "\n".join(lines)


def _split_row(line: str) -> list[str]:
    s = line.strip()
    if not (s.startswith("|") and s.endswith("|")):
        raise ValueError(f"not a table row: {line!r}")
    cells, cur, i = [], "", 1
    while i < len(s) - 1:
        ch = s[i]
        if ch == "\\" and i + 1 < len(s) - 1 and s[i + 1] == "|":
            cur += "|"
            i += 2
            continue
        if ch == "|":
            cells.append(cur.strip())
            cur = ""
        else:
            cur += ch
        i += 1
    cells.append(cur.strip())
    return cells


def parse_paper_table(markdown: str) -> tuple[dict[str, dict[str, dict[str, float | None]]], dict[str, dict[str, str]]]:
    """Read a table written by :func:`paper_table` back.

    Args:
        markdown: text containing the table (other lines before/after are skipped; the
            first line starting with ``| Model |`` is its header).

    Returns:
        ``(tables, extra_columns)`` as :func:`paper_table` takes them; ``n/a`` reads as
        ``None``.

    Raises:
        ValueError: no table, or a malformed row (the message gives the line number).
    """
    lines = markdown.splitlines()
    start = next((i for i, l in enumerate(lines) if l.strip().startswith("| Model |")), None)
    if start is None:
        raise ValueError("markdown: no table with a '| Model |' header")
    head = _split_row(lines[start])
    if "keypoint" not in head:
        raise ValueError(f"markdown line {start + 1}: header has no 'keypoint' column")
    kcol = head.index("keypoint")
    extra_names, columns = head[1:kcol], head[kcol + 1 :]
    tables: dict[str, dict[str, dict[str, float | None]]] = {}
    extra: dict[str, dict[str, str]] = {}
    model = None
    for n in range(start + 2, len(lines)):
        line = lines[n]
        if not line.strip().startswith("|"):
            break
        cells = _split_row(line)
        if len(cells) != len(head):
            raise ValueError(f"markdown line {n + 1}: {len(cells)} cells, header has {len(head)}")
        if cells[0]:
            model = cells[0]
            tables[model] = {}
            if extra_names:
                extra[model] = dict(zip(extra_names, cells[1:kcol]))
        if model is None:
            raise ValueError(f"markdown line {n + 1}: a row before any model name")
        row: dict[str, float | None] = {}
        for c, v in zip(columns, cells[kcol + 1 :]):
            if v == "n/a":
                row[c] = None
            else:
                try:
                    row[c] = float(v)
                except ValueError:
                    raise ValueError(f"markdown line {n + 1}, column {c!r}: not a number: {v!r}") from None
        tables[model][cells[kcol]] = row
    return tables, extra


def _json_safe(x):
    if isinstance(x, Mapping):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_report(
    out_dir: str | os.PathLike,
    tables: Mapping[str, Table],
    *,
    title: str = "Evaluation",
    notes: Sequence[str] = (),
    figures: Mapping[str, object] | None = None,
    extra_columns: Mapping[str, Mapping[str, object]] | None = None,
    metrics: Mapping | None = None,
    digits: int = 2,
) -> Path:
    """Write a report folder atomically: ``report.md``, ``tables.json`` and the figures.

    Args:
        out_dir: the folder; an existing one is replaced as a whole (the new folder is
            written beside it, then swapped in: readers never see a half-written report).
        tables: as :func:`paper_table`.
        title: the ``#`` heading.
        notes: lines written as a bullet list under the table.
        figures: ``{file name ending in .png: matplotlib Figure or PNG bytes}``, embedded
            in ``report.md`` in this order.
        extra_columns, digits: as :func:`paper_table`.
        metrics: optional extra JSON-able content, written as ``metrics.json``.

    Returns:
        ``out_dir`` as a ``Path``.
    """
    out = Path(out_dir)
    figures = dict(figures or {})
    for name in figures:
        if not name.endswith(".png") or "/" in name or os.sep in name:
            raise ValueError(f"figures: file name {name!r} must be a plain name ending in .png")
    table_md = paper_table(tables, extra_columns=extra_columns, digits=digits)
    out.parent.mkdir(parents=True, exist_ok=True)
    staged = make_temp_dir(f".{out.name}.new.", out.parent)  # the umask's mode, not mkdtemp's 0700
    try:
        lines = [f"# {title}", "", table_md, ""]
        lines += [f"- {n}" for n in notes] + ([""] if notes else [])
        for name, fig in figures.items():
            if isinstance(fig, (bytes, bytearray)):
                data = bytes(fig)
            else:
                from dpm4d_torch.evaluation.plots import figure_png  # deferred: matplotlib, for the pictures only

                data = figure_png(fig)
            atomic_write_bytes(staged / name, data)
            lines += [f"![{name}]({name})", ""]
        atomic_write_text(staged / "report.md", "\n".join(lines))
        payload = {"tables": tables, "extra_columns": extra_columns or {}}
        atomic_write_text(staged / "tables.json", dumps_json(_json_safe(payload), indent=2) + "\n")
        if metrics is not None:
            atomic_write_text(staged / "metrics.json", dumps_json(_json_safe(metrics), indent=2) + "\n")
        return atomic_replace_dir(staged, out)
    except BaseException:
        import shutil

        shutil.rmtree(staged, ignore_errors=True)
        raise
