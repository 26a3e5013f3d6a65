"""Aggregation and reports: per task and method the Table 2 metrics over seeds with bootstrap intervals,
improvement factors and separation, written as Markdown and CSV, and the learning curves."""

from __future__ import annotations

import csv
import io
import math
import pathlib

import numpy as np

from diagrams.files import write_text_atomic
from diagrams.learners.methods import METHODS as METHOD_REGISTRY

from .profiles import method_label, task_label

# (key in the JSON/CSV, field of LearningCurveMetrics, lower is better, table label)
TABLE_METRICS = (
    ("convergence_episodes", "convergence_episode", True, "Conv. (episodes)"),
    ("data_interactions", "data_efficiency", True, "Data (env steps)"),
    ("jumpstart", "jumpstart", False, "Jump."),
)


def _spread(values) -> float:
    values = np.asarray(values, dtype=float)
    return float(values.std(ddof=1)) if values.size > 1 else 0.0


def aggregate(runs: list, tasks=None, methods=None, ours: str = "sf-gpi") -> dict:
    """{task: {"methods": {method: {metric key: {"mean", "std", "interval", "values"}, "converged", "seeds"}},
    "improvement": ..., "improvement_vs_mbpo": ..., "separation": ...}}.

    improvement: `ours` over the strongest other method that is not a variant of ours (the best mean per
    metric, lower-is-better respected), with which one it was; improvement_vs_mbpo: over MBPO when it ran;
    separation: per control and baseline, per metric, whether the 95 % bootstrap intervals of `ours` and it
    do not overlap and whether `ours` is the better one."""
    from sf_policy.metrics import bootstrap_interval, improvement_factor, separates

    if not runs:
        raise ValueError("runs: expected at least one run result")
    tasks = list(tasks) if tasks is not None else list(dict.fromkeys(r["task"] for r in runs))
    methods = list(methods) if methods is not None else list(dict.fromkeys(r["method"] for r in runs))
    summary = {}
    for task in tasks:
        entry = {}
        for method in methods:
            chosen = [r for r in runs if r["task"] == task and r["method"] == method]
            if not chosen:
                continue
            stats = {
                "seeds": len(chosen),
                "converged": int(sum(bool(r["metrics"]["converged"]) for r in chosen)),
                "asymptotic_success": float(np.mean([r["metrics"]["asymptotic_success"] for r in chosen])),
                "budget": int(chosen[0]["metrics"]["budget"]),
            }
            for key, metric, _, _ in TABLE_METRICS:
                values = [float(r["metrics"][metric]) for r in chosen]
                stats[key] = {
                    "mean": float(np.mean(values)),
                    "std": _spread(values),
                    "interval": list(bootstrap_interval(values)),
                    "values": values,
                }
            entry[method] = stats
        improvement, versus_mbpo, separation = {}, {}, {}
        others = [m for m in entry if m != ours and (m not in METHOD_REGISTRY or METHOD_REGISTRY[m].kind != "variant")]
        if ours in entry and others:
            for key, _, lower, _ in TABLE_METRICS:
                means = {m: entry[m][key]["mean"] for m in others}
                strongest = (min if lower else max)(means, key=means.get)
                improvement[key] = {
                    "factor": improvement_factor(entry[ours][key]["mean"], means[strongest], lower_is_better=lower),
                    "baseline": strongest,
                    "lower_is_better": lower,
                }
                if "mbpo" in entry:
                    versus_mbpo[key] = {
                        "factor": improvement_factor(
                            entry[ours][key]["mean"], entry["mbpo"][key]["mean"], lower_is_better=lower
                        ),
                        "baseline": "mbpo",
                        "lower_is_better": lower,
                    }
            for other in others:
                separation[other] = {}
                for key, _, lower, _ in TABLE_METRICS:
                    mine, theirs = entry[ours][key], entry[other][key]
                    better = mine["mean"] < theirs["mean"] if lower else mine["mean"] > theirs["mean"]
                    separation[other][key] = {
                        "separates": separates(tuple(mine["interval"]), tuple(theirs["interval"])),
                        "ours_better": bool(better),
                    }
        summary[task] = {
            "methods": entry,
            "improvement": improvement,
            "improvement_vs_mbpo": versus_mbpo,
            "separation": separation,
        }
    return summary


def headline(summary: dict) -> dict:
    """The last-line JSON of `dvrk-sf compare --json`: {task: {method: {metric key: mean, metric key +
    "_interval": [low, high], "censored": k, "seeds": n}}}."""
    out = {}
    for task, entry in summary.items():
        out[task] = {}
        for method, stats in entry["methods"].items():
            row = {"seeds": stats["seeds"], "censored": stats["seeds"] - stats["converged"]}
            for key, _, _, _ in TABLE_METRICS:
                row[key] = stats[key]["mean"]
                row[f"{key}_interval"] = stats[key]["interval"]
            out[task][method] = row
    return out


def format_value(value: float, digits: int) -> str:
    """`value` with `digits` decimals; 'n/a' for None or NaN, 'inf' for an infinity."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    if math.isinf(value):
        return "inf"
    return f"{value:.{digits}f}"


def _separation_text(separation: dict, key: str) -> str:
    """'greedy-z no; sf-gpi-nonhuman yes (better)' for one metric; controls first."""
    parts = []
    for other in sorted(
        separation, key=lambda m: (METHOD_REGISTRY[m].kind != "control" if m in METHOD_REGISTRY else True, m)
    ):
        cell = separation[other][key]
        verdict = ("yes, better" if cell["ours_better"] else "yes, worse") if cell["separates"] else "no"
        parts.append(f"{other} {verdict}")
    return "; ".join(parts) or "–"


def table_rows(summary: dict) -> list:
    """One row per (task, metric): task, metric, per method 'mean [low, high]' (censored runs marked), the
    factors over the strongest other method and over MBPO, and the separation from each other method."""
    rows = []
    methods = list(dict.fromkeys(m for entry in summary.values() for m in entry["methods"]))
    for task, entry in summary.items():
        for key, _, lower, label in TABLE_METRICS:
            digits = 2 if key == "jumpstart" else 1
            row = {"task": task, "metric": key, "label": label, "lower_is_better": lower}
            for method in methods:
                stats = entry["methods"].get(method)
                if stats is None:
                    row[method] = None
                    continue
                low, high = stats[key]["interval"]
                row[method] = {
                    "mean": stats[key]["mean"],
                    "std": stats[key]["std"],
                    "low": low,
                    "high": high,
                    "seeds": stats["seeds"],
                    "censored": stats["seeds"] - stats["converged"],
                    "text": f"{format_value(stats[key]['mean'], digits)} "
                    f"[{format_value(low, digits)}, {format_value(high, digits)}]",
                }
            factor = entry["improvement"].get(key)
            row["improvement"] = None if factor is None else factor["factor"]
            row["versus"] = None if factor is None else factor["baseline"]
            mbpo = entry.get("improvement_vs_mbpo", {}).get(key)
            row["improvement_vs_mbpo"] = None if mbpo is None else mbpo["factor"]
            row["separation"] = _separation_text(entry.get("separation", {}), key)
            rows.append(row)
    return rows


def write_table(summary: dict, run_dir, header: str = "", stem: str = "table2") -> dict:
    """Table 2 as `<stem>.md` and `<stem>.csv` in `run_dir`; returns {"markdown": path, "csv": path}."""
    run_dir = pathlib.Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    rows = table_rows(summary)
    methods = list(dict.fromkeys(m for entry in summary.values() for m in entry["methods"]))
    from sf_policy.metrics import DEFINITIONS

    lines = ["# Table 2: SF-GPI against the controls and the baselines on the simulated tasks", ""]
    if header:
        lines += [f"Run: {header}.", ""]
    lines += [
        "Mean [95 % bootstrap interval] over seeds (pretraining and adaptation seeds vary together); "
        "`(c k/n)` marks k of n seeds censored at the budget (never converged: the value is a bound). "
        "Imp.(x) = SF-GPI over the strongest other method for that metric (variants of SF-GPI excluded) and "
        "over MBPO; baseline/ours for lower-is-better metrics, ours/baseline for jumpstart. "
        "'Separates' says, per other method, whether the intervals of SF-GPI and it do not overlap.",
        "",
    ]
    lines.append(
        "| Task | Metric | "
        + " | ".join(method_label(m) for m in methods)
        + " | Imp.(x) | vs | Imp. vs MBPO (x) | Separates |"
    )
    lines.append("|---|---|" + "---|" * len(methods) + "---|---|---|---|")
    for row in rows:
        cells = []
        for method in methods:
            cell = row[method]
            if cell is None:
                cells.append("–")
                continue
            text = cell["text"]
            if row["metric"] != "jumpstart" and cell["censored"]:
                text += f" (c {cell['censored']}/{cell['seeds']})"
            cells.append(text)
        factor = "–" if row["improvement"] is None else format_value(row["improvement"], 2)
        versus = "–" if row["versus"] is None else method_label(row["versus"])
        mbpo = "–" if row["improvement_vs_mbpo"] is None else format_value(row["improvement_vs_mbpo"], 2)
        lines.append(
            f"| {task_label(row['task'])} | {row['label']} | "
            + " | ".join(cells)
            + f" | {factor} | {versus} | {mbpo} | {row['separation']} |"
        )
    lines += ["", "Definitions (sf_policy.metrics):", ""]
    for key in ("convergence_episode", "data_efficiency", "jumpstart", "improvement_factor", "interval", "separates"):
        lines.append(f"- **{key}**: {DEFINITIONS[key]}")
    lines += ["", "Methods (diagrams.learners.methods):", ""]
    for method in methods:
        if method in METHOD_REGISTRY:
            entry = METHOD_REGISTRY[method]
            lines.append(f"- **{entry.label}** (`{method}`, {entry.kind}): {entry.description or entry.label}")
    markdown = run_dir / f"{stem}.md"
    write_text_atomic(markdown, "\n".join(lines) + "\n")

    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(
        ["task", "metric", "lower_is_better"]
        + [f"{m}_{part}" for m in methods for part in ("mean", "std", "low", "high", "censored", "seeds")]
        + ["improvement_factor", "versus_baseline", "improvement_vs_mbpo", "separation"]
    )
    for row in rows:
        values = [row["task"], row["metric"], int(row["lower_is_better"])]
        for method in methods:
            cell = row[method]
            values += (
                [""] * 6
                if cell is None
                else [
                    repr(cell["mean"]),
                    repr(cell["std"]),
                    repr(cell["low"]),
                    repr(cell["high"]),
                    cell["censored"],
                    cell["seeds"],
                ]
            )
        values += [
            "" if row["improvement"] is None else repr(row["improvement"]),
            row["versus"] or "",
            "" if row["improvement_vs_mbpo"] is None else repr(row["improvement_vs_mbpo"]),
            row["separation"],
        ]
        writer.writerow(values)
    path_csv = run_dir / f"{stem}.csv"
    write_text_atomic(path_csv, buffer.getvalue())
    return {"markdown": markdown, "csv": path_csv}


def curves_by(runs: list, task: str, key: str = "method", labels=None) -> dict:
    """{label: (seeds, episodes) score array} for the runs of `task`, grouped by `key`."""
    grouped = {}
    for run in runs:
        if run["task"] == task:
            grouped.setdefault(run[key], []).append(run["scores"])
    order = labels if labels is not None else list(grouped)
    out = {}
    for label in order:
        if label in grouped:
            length = min(len(s) for s in grouped[label])
            out[label] = np.array([s[:length] for s in grouped[label]], dtype=float)
    return out


def write_learning_curves(runs: list, run_dir, tasks, methods, smooth: int = 1, prefix: str = "curves") -> dict:
    from diagrams.experiments.plots import plot_learning_curves

    files = {}
    for task in tasks:
        curves = curves_by(runs, task, "method", list(methods))
        if not curves:
            continue
        named = {method_label(m): v for m, v in curves.items()}
        smoothing = max(1, min(int(smooth), min(v.shape[1] for v in named.values())))
        path = pathlib.Path(run_dir) / f"{prefix}-{task}.png"
        plot_learning_curves(
            named, path, f"{task_label(task)}: episode score (mean, min-max band over seeds)", smooth=smoothing
        )
        files[f"curves-{task}"] = path
    return files


def with_interval(stats: dict, digits: int) -> str:
    """'mean [low, high]' of one metric's stats in aggregate()."""
    low, high = stats["interval"]
    return f"{stats['mean']:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"
