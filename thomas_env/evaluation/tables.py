"""The paper tables laid out: table dicts, Markdown (rates in %, distances in m, the paper's
units) and CSV (rates as fractions, as every machine-readable output of the project), with the
paper's published numbers (:mod:`thomas_env.evaluation.paper`, percent) beside the measured
ones; the N sweep and the real-traffic check as Markdown; the whole benchmark report as one
Markdown document (:func:`report_markdown`).

Pure functions of the dicts :func:`thomas_env.evaluation.benchmark.run_benchmark` returns;
:func:`thomas_env.evaluation.report.write_report` writes them to files.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence

from thomas_env.evaluation.paper import JOINT_COLUMNS, MARGINAL_COLUMNS, RATE_KEYS, PaperRow

#: metrics of the real-traffic table, shown beside the split's
REAL_CHECK_METRICS = ("minFDE", "MR", "minSFDE", "SMR", "SCR", "cSMR")


def build_table(rows: Sequence[PaperRow], results: Sequence[dict], *, kernel: str = "",
                title: str = "") -> dict:
    """One paper table from ``results`` (entries of ``thomas-env evaluate --json``).

    Returns:
        ``{"title", "kernel", "columns", "rows"}``; each row holds ``predictor``, ``method``,
        ``output``, ``sampling``, ``objective``, ``available`` (a result exists), the
        measured values under their result keys (``minADE`` ... ``cSMR``, rates as
        fractions; None when unavailable), ``kernel``, ``cases``, ``ms_per_scene``, ``paper``
        (published numbers, rates in percent) and ``note``.
    """
    by_id = {r["predictor"]: r for r in results}
    out = []
    for row in rows:
        r = by_id.get(row.predictor)
        rec = {
            "predictor": row.predictor,
            "method": row.method,
            "output": row.output,
            "sampling": row.sampling,
            "objective": row.objective,
            "available": r is not None,
        }
        for _, key in MARGINAL_COLUMNS + JOINT_COLUMNS:
            rec[key] = None if r is None else r.get(key)
        rec["kernel"] = (r or {}).get("kernel") or kernel
        rec["cases"] = None if r is None else r.get("cases")
        rec["ms_per_scene"] = None if r is None else r.get("ms_per_scene")
        rec["paper"] = dict(row.paper)
        rec["note"] = row.note
        out.append(rec)
    columns = ([f"marginal {c}" for c, _ in MARGINAL_COLUMNS]
               + [f"joint {c}" for c, _ in JOINT_COLUMNS])
    return {"title": title, "kernel": kernel, "columns": columns, "rows": out}


def _fmt(key: str, v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{100.0 * v:.1f}" if key in RATE_KEYS else f"{v:.2f}"


def _fmt_paper(key: str, v) -> str:
    if v is None:
        return "-"
    return f"{v:.1f}" if key in RATE_KEYS else f"{v:.2f}"


def table_markdown(table: dict, *, ablation: bool = False, paper: bool = True) -> str:
    """Markdown in the paper's layout (rates in %, distances in m).

    Args:
        table: from :func:`build_table`.
        ablation: Table 2 layout (output, sampling, objective first) instead of Table 1's.
        paper: add the published numbers as a second line per row (in italics).
    """
    lead = ["Output", "Sampling", "Objective"] if ablation else ["Method"]
    cols = [f"{c} (marg.)" for c, _ in MARGINAL_COLUMNS] + [f"{c} (joint)"
                                                          for c, _ in JOINT_COLUMNS]
    head = lead + ["predictor"] + cols + ["kernel", "cases", "ms/scene"]
    lines = []
    if table.get("title"):
        lines += [f"**{table['title']}**", ""]
    lines += [
        "Marginal: best mode per agent; joint: best mode per scene. Rates in %, distances in "
        "m; SCR/cMR with the " + (table.get("kernel") or "?") + " collision kernel."
        + (" Rows in italics: the paper's numbers (INTERACTION v1.2 validation)." if paper
           else ""),
        "",
        "| " + " | ".join(head) + " |",
        "|" + "|".join(["---"] * (len(lead) + 1) + ["---:"] * (len(head) - len(lead) - 1)) + "|",
    ]
    keys = [k for _, k in MARGINAL_COLUMNS + JOINT_COLUMNS]
    for r in table["rows"]:
        first = [r["output"], r["sampling"], r["objective"]] if ablation else [r["method"]]
        if r["available"]:
            cells = [_fmt(k, r[k]) for k in keys]
            ms = r["ms_per_scene"]
            tail = [r["kernel"] or "", str(r["cases"]),
                    "n/a" if ms is None else f"{ms:.3g}"]
        else:
            cells = ["not available"] + [""] * (len(keys) - 1)
            tail = ["", "", ""]
        lines.append("| " + " | ".join(first + [f"`{r['predictor']}`"] + cells + tail) + " |")
        if paper and r["paper"]:
            pcells = [_fmt_paper(k, r["paper"].get(k)) for k in keys]
            blank = [""] * len(first)
            lines.append("| " + " | ".join(blank + ["*paper*"] + [f"*{c}*" for c in pcells]
                                            + ["", "", ""]) + " |")
    notes = [f"`{r['predictor']}`: {r['note']}" for r in table["rows"] if r["note"]]
    if notes:
        lines += [""] + [f"- {n}" for n in notes]
    return "\n".join(lines) + "\n"


def table_csv(table: dict) -> str:
    """CSV of a table: one line per row, rates as fractions, paper numbers (%) as
    ``paper_*`` columns."""
    keys = [k for _, k in MARGINAL_COLUMNS + JOINT_COLUMNS]
    fields = (["predictor", "method", "output", "sampling", "objective", "available"] + keys
              + ["kernel", "cases", "ms_per_scene"] + [f"paper_{k}" for k in keys])
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(fields)
    for r in table["rows"]:
        w.writerow([r["predictor"], r["method"], r["output"], r["sampling"], r["objective"],
                    r["available"]]
                   + ["" if r[k] is None else repr(float(r[k])) for k in keys]
                   + [r["kernel"], "" if r["cases"] is None else r["cases"],
                      "" if r["ms_per_scene"] is None else repr(float(r["ms_per_scene"]))]
                   + ["" if r["paper"].get(k) is None else r["paper"][k] for k in keys])
    return buf.getvalue()


def sweep_markdown(sweep: dict) -> str:
    """Markdown of the N sweep (MR in %, ms per scene)."""
    if not sweep or not sweep.get("points"):
        reason = (sweep or {}).get("skipped", "not run")
        return f"N sweep: {reason}\n"
    lines = [
        f"N sweep of `{sweep['predictor']}` (last refinement count N2, N1 = "
        f"{sweep['n1']}): marginal MR_{sweep['k']} on {sweep['cases']} cases "
        f"(evenly spread over the split), N in {sweep['values']}.",
        "",
        "| N | points / agent | MR [%] | ms/scene |",
        "|---:|---:|---:|---:|",
    ]
    for p in sweep["points"]:
        ms = p["ms_per_scene"]
        lines.append(f"| {p['n']} | {p['points_per_agent']} | {_fmt('MR', p['MR'])} | "
                     f"{'n/a' if ms is None else f'{ms:.3g}'} |")
    return "\n".join(lines) + "\n"


def report_markdown(report: dict) -> str:
    """The whole benchmark as one Markdown document (both tables and the sweep)."""
    s = report.get("settings", {})
    parts = [
        "# THOMAS paper tables, rerun",
        "",
        f"Data: {s.get('data', '?')} [{s.get('split', '?')}], {s.get('scenes', '?')} cases, "
        f"K = {s.get('k', '?')}, collision kernel {report.get('kernel', '?')}, "
        f"miss: {s.get('miss', '?')} (speed {s.get('miss_speed', '?')}).",
        "",
        table_markdown(report["table1"], ablation=False),
        table_markdown(report["table2"], ablation=True),
        sweep_markdown(report.get("n_sweep") or {}),
        real_check_markdown(report),
    ]
    skipped = report.get("skipped") or []
    if skipped:
        parts += ["Skipped predictors:", ""]
        parts += [f"- `{x['predictor']}`: {x['reason']}" for x in skipped]
        parts.append("")
    return "\n".join(parts)


def real_check_markdown(report: dict) -> str:
    """The split's and the real-traffic check's metrics side by side (rates in %)."""
    real = report.get("real_check") or {}
    if "results" not in real:
        return f"Real-traffic check: {real.get('skipped', 'not run')}.\n"
    val = {r["predictor"]: r for r in report.get("results", [])}
    head = ("| predictor | " + " | ".join(f"{m} val / real" for m in REAL_CHECK_METRICS)
            + " | standing moved > 1 m (real) |")
    lines = [f"Real-traffic check beside the split ({real['cases']} windows of "
             f"{real['source']}). Distances in m, rates in %. Models trained on generated "
             "scenes only: the real column is the warning light. Last column: share of the "
             "scored agents that stood still in their history (within 0.1 m) whose most "
             "probable mode moves them more than 1 m.", "", head,
             "|---" * (2 + len(REAL_CHECK_METRICS)) + "|"]

    def standing(r) -> str:
        share = r.get("standing_moved_share")
        return "-" if share is None else f"{100 * share:.1f} % of {r['standing_agents']}"

    def cell(r, m):
        v = None if r is None else r.get(m)
        if v is None:
            return "-"
        return f"{100 * v:.1f}" if m in RATE_KEYS else f"{v:.2f}"

    for r in real["results"]:
        v = val.get(r["predictor"])
        lines.append(f"| {r['predictor']} | " + " | ".join(
            f"{cell(v, m)} / {cell(r, m)}" for m in REAL_CHECK_METRICS)
            + f" | {standing(r)} |")
    return "\n".join(lines) + "\n"
