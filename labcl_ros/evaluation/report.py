"""Evaluation summaries as JSON-ready dictionaries, a printable table and a PR-curve figure."""

from __future__ import annotations

import dataclasses

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from labcl_ros.evaluation.matching import EvalConfig
from labcl_ros.evaluation.metrics import KindSummary, OperatingPoint, Summary

KINDS = ("junctions", "slots")


def kind_dict(kind: KindSummary, with_curve: bool = True) -> dict:
    point = kind.operating
    data = {
        "precision": point.precision,
        "recall": point.recall,
        "average_precision": kind.average_precision,
        "threshold": point.threshold,
        "true_positives": point.true_positives,
        "false_positives": point.false_positives,
        "false_negatives": point.false_negatives,
        "predictions": kind.num_predictions,
        "labels": kind.num_labels,
    }
    if with_curve:
        data["curve"] = {
            "thresholds": kind.curve.thresholds.tolist(),
            "precision": kind.curve.precision.tolist(),
            "recall": kind.curve.recall.tolist(),
        }
    return data


def summary_dict(overall: Summary, by_category: dict[str, Summary], config: EvalConfig,
                 skipped: list[str], sources: dict[str, str | None]) -> dict:
    """Everything `summary.json` holds; `sources` names the checkpoint, data and params used."""
    return {
        **sources,
        "eval_config": dataclasses.asdict(config),
        "images": overall.num_images,
        "skipped": skipped,
        **{kind: kind_dict(getattr(overall, kind)) for kind in KINDS},
        "categories": {
            name: {"images": summary.num_images,
                   **{kind: kind_dict(getattr(summary, kind), with_curve=False) for kind in KINDS}}
            for name, summary in by_category.items()
        },
    }


def _number(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.4f}"


def format_overall(overall: Summary) -> str:
    lines = [f"{overall.num_images} images"]
    for kind in KINDS:
        summary: KindSummary = getattr(overall, kind)
        point = summary.operating
        lines.append(
            f"{kind:<10} precision {_number(point.precision)}  recall {_number(point.recall)}  "
            f"AP {_number(summary.average_precision)}  (TP {point.true_positives}, FP {point.false_positives}, "
            f"FN {point.false_negatives} at score >= {point.threshold:g})"
        )
    return "\n".join(lines)


def format_categories(by_category: dict[str, Summary]) -> str:
    """A fixed-width table, one row per category; empty when the data has no categories."""
    if not by_category:
        return ""
    width = max(len("category"), *(len(name) for name in by_category))
    header = (f"{'category':<{width}}  images  junc P  junc R  junc AP  slot P  slot R  slot AP")
    rows = [header, "-" * len(header)]
    for name, summary in by_category.items():
        j, s = summary.junctions, summary.slots
        rows.append(
            f"{name:<{width}}  {summary.num_images:>6}  {_cell(j.operating.precision)}  {_cell(j.operating.recall)}  "
            f"{_cell(j.average_precision, 7)}  {_cell(s.operating.precision)}  {_cell(s.operating.recall)}  "
            f"{_cell(s.average_precision, 7)}"
        )
    return "\n".join(rows)


def _cell(value: float | None, width: int = 6) -> str:
    return f"{'n/a' if value is None else f'{value:.3f}':>{width}}"


def f1_score(point: OperatingPoint) -> float | None:
    """The harmonic mean of precision and recall; None where either is undefined."""
    p, r = point.precision, point.recall
    if p is None or r is None:
        return None
    return 2.0 * p * r / (p + r) if p + r > 0 else 0.0


def sweep_row(threshold: float, points: dict[str, OperatingPoint]) -> dict:
    """One threshold of a sweep: precision, recall and F1 of each kind (junctions, slots, ...)."""
    return {"threshold": threshold,
            **{kind: {"precision": point.precision, "recall": point.recall, "f1": f1_score(point)}
               for kind, point in points.items()}}


def format_sweep(rows: list[dict]) -> str:
    """The sweep as a table: a row per threshold, precision / recall (F1) per kind."""
    kinds = [key for key in rows[0] if key != "threshold"]
    lines = ["threshold sweep, precision / recall (F1):",
             "threshold  " + "  ".join(f"{kind:<22}" for kind in kinds)]
    for row in rows:
        cells = [f"{_number(row[k]['precision'])} / {_number(row[k]['recall'])} ({_cell(row[k]['f1'], 5).strip()})"
                 for k in kinds]
        lines.append(f"{row['threshold']:<9g}  " + "  ".join(f"{cell:<22}" for cell in cells))
    return "\n".join(lines)


def pr_figure(overall: Summary, title: str = "PS2.0 precision-recall") -> Figure:
    """Junction and slot PR curves with the operating point marked; rendered by Agg."""
    figure = Figure(figsize=(6.0, 5.0), dpi=100)
    FigureCanvasAgg(figure)
    axes = figure.add_subplot(1, 1, 1)
    for kind, colour in zip(KINDS, ("tab:blue", "tab:orange")):
        summary: KindSummary = getattr(overall, kind)
        ap = _number(summary.average_precision)
        axes.plot(summary.curve.recall, summary.curve.precision, color=colour, label=f"{kind} (AP {ap})")
        point = summary.operating
        if point.precision is not None and point.recall is not None:
            axes.plot([point.recall], [point.precision], "o", color=colour,
                      label=f"{kind} at score >= {point.threshold:g}")
    axes.set_xlim(0.0, 1.02)
    axes.set_ylim(0.0, 1.02)
    axes.set_xlabel("recall")
    axes.set_ylabel("precision")
    axes.set_title(f"{title} ({overall.num_images} images)")
    axes.grid(True, alpha=0.3)
    axes.legend(loc="best")
    figure.tight_layout()
    return figure
