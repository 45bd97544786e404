"""Report writers: terminal table, Markdown and JSON payloads from method summaries (dicts)."""

from __future__ import annotations

import math
from typing import Any


def _f(v: Any, fmt: str = ".4f") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return format(v, fmt)


_COLUMNS: list[tuple[str, str, str]] = [
    ("t_err [%]", "t_err_pct", ".4f"),
    ("r_err [deg/100m]", "r_err_deg_per_100m", ".4f"),
    ("segments", "segments", "d"),
    ("ATE none [m]", "ate_none", ".4f"),
    ("ATE SE3 [m]", "ate_se3", ".4f"),
    ("ATE Sim3 [m]", "ate_sim3", ".4f"),
    ("RPE 1f [m]", "rpe_1f_m_mean", ".4f"),
    ("RPE 1f [deg]", "rpe_1f_deg_mean", ".4f"),
    ("frames", "frames", "d"),
]


def _row(summary: dict[str, Any]) -> dict[str, Any]:
    r = dict(summary)
    for a in ("none", "se3", "sim3"):
        r[f"ate_{a}"] = summary["ate_m"][a]
    return r


def summary_rows(summaries: dict[str, dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    """Header and formatted rows (one per method) of the summary table."""
    header = ["method"] + [c[0] for c in _COLUMNS]
    rows = []
    for name, s in summaries.items():
        r = _row(s)
        rows.append([name] + [_f(r.get(key), fmt) for _, key, fmt in _COLUMNS])
    return header, rows


def terminal_table(summaries: dict[str, dict[str, Any]]) -> str:
    """Fixed-width text table of the methods' headline numbers."""
    header, rows = summary_rows(summaries)
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    def line(cells: list[str]) -> str:
        return "  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(cells, widths)))

    out = [line(header), line(["-" * w for w in widths])] + [line(r) for r in rows]
    return "\n".join(out)


def markdown_report(summaries: dict[str, dict[str, Any]], title: str = "Trajectory evaluation",
                    gt_desc: str = "", plots: list[str] | None = None) -> str:
    """Markdown report: summary table, per-length devkit tables, per-sequence table, plots."""
    header, rows = summary_rows(summaries)
    md = [f"# {title}", ""]
    if gt_desc:
        md += [f"Ground truth: {gt_desc}", ""]
    md += [
        "KITTI devkit metric: segments of 100..800 m, every 10th frame as start, mean over all segments "
        "(pooled across sequences). ATE: RMSE of positions after the named Umeyama alignment. "
        "RPE 1f: mean per-frame relative error.",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "|".join("---" for _ in header) + "|",
    ]
    md += ["| " + " | ".join(r) + " |" for r in rows]
    for name, s in summaries.items():
        md += ["", f"## {name}", ""]
        if s.get("note"):
            md += [f"> {s['note']}", ""]
        md += [
            "| length [m] | segments | t_err [%] | r_err [deg/100m] | RPE [m] | RPE [deg] |",
            "|---|---|---|---|---|---|",
        ]
        for r in s["per_length"]:
            md.append(
                f"| {r['length_m']:.0f} | {r['segments']} | {_f(r['t_err_pct'])} | {_f(r['r_err_deg_per_100m'])} "
                f"| {_f(r['rpe_m_mean'])} | {_f(r['rpe_deg_mean'])} |"
            )
        if "sim3_scale" in s:
            md += ["", f"Sim(3) scale: {s['sim3_scale']:.6f}; devkit arithmetic: {s['devkit_arithmetic']}."]
        if "sequences" in s:
            sh, sr = summary_rows(s["sequences"])
            md += ["", "Per sequence:", "", "| " + " | ".join(["sequence"] + sh[1:]) + " |",
                   "|" + "|".join("---" for _ in sh) + "|"]
            md += ["| " + " | ".join(r) + " |" for r in sr]
        if "loops" in s:
            md += ["", "Loop closure:", "", "| key | value |", "|---|---|"]
            md += [f"| {k} | {_f(v, '.4f') if isinstance(v, float) else v} |" for k, v in s["loops"].items()]
    if plots:
        md += ["", "## Plots", ""] + [f"![{p}]({p})" for p in plots]
    return "\n".join(md) + "\n"
