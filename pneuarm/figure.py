"""Every figure pneuarm writes goes through here: labels from the definitions, a check, the file.

Axis labels come from the one metric table (:data:`pneuarm.labels.METRICS`) and from the
controllers' parameter definitions (their unit, ``pneuarm.params.param``; their name in words,
:data:`pneuarm.labels.PARAMETER_NAMES`). :func:`save_figure` draws the figure first and refuses
to write it (``ValueError`` naming the figure and each fault) when

- a text shows a raw column name (snake_case, e.g. ``stiffness_n_per_m``),
- an axis with numbers has no name or no unit ("(N/m)", "(-)" for a pure number),
- a title, label or legend reaches outside the image (cut off), or
- neither the figure nor each of its panels has a title.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

from pneuarm.labels import PARAMETER_NAMES, label, split_unit

RAW_NAME = re.compile(r"(?<![A-Za-z0-9\\{])[a-z][a-z0-9]*(?:_[a-z0-9]+)+(?![A-Za-z0-9])")
"""A snake_case word: a column or parameter name shown as it is stored."""
_NUMBER = re.compile(r"^[−\-+]?(\d+\.?\d*|\.\d+)([eE][−\-+]?\d+)?%?$")
_POWER = re.compile(r"^(\d+(\.\d+)?\\times)?10\^\{?[−\-]?\d+\}?$")


def display_unit(unit: str) -> str:
    """A unit as a parameter definition writes it, for an axis: ``1/m^2`` -> ``1/m²``."""
    return unit.replace("^2", "²").replace("^3", "³")


def parameter_label(controller: str, name: str) -> str:
    """"name in words (unit)" of a controller's parameter; the unit from its definition."""
    from pneuarm.control.base import registry

    cls = registry().get(controller)
    fields = {f.name: f for f in dataclasses.fields(cls.Params)} if cls is not None else {}
    unit = fields[name].metadata.get("unit") if name in fields else split_unit(name)[1]
    words = PARAMETER_NAMES.get(name, split_unit(name)[0].replace("_", " "))
    return f"{words} ({display_unit(unit or '-')})"


def column_label(column: str, rows: list[dict] = ()) -> str:
    """The axis label of a results column: a metric, a controller parameter
    ``param.<name>``, or ``dominant_value`` (each plotted controller's dominant tuning
    parameter, from ``rows``, controllers in name order: "target stiffness k of impedance or
    stiffness bound K_max of mpc-v1, mpc-v2 (N/m)")."""
    if column == "dominant_value" or column.startswith("param."):
        by_label: dict[str, list[str]] = {}
        for c, p in sorted({(r["controller"], r.get("dominant") if column == "dominant_value"
                             else column.removeprefix("param.")) for r in rows}):
            if p:
                by_label.setdefault(parameter_label(c, p), []).append(c)
        if not by_label:
            return "dominant tuning parameter (-)" if column == "dominant_value" else label(column[6:])
        units = {lab.rsplit(" (", 1)[1] for lab in by_label}
        if len(by_label) == 1:
            return next(iter(by_label))
        names = [f"{lab.rsplit(' (', 1)[0]} of {', '.join(cs)}" for lab, cs in by_label.items()]
        if len(units) == 1:
            return " or ".join(names) + " (" + units.pop()
        return " or ".join(f"{n} ({lab.rsplit(' (', 1)[1]}" for n, lab in zip(names, by_label))
    return label(column)


def _numeric(text: str) -> bool:
    t = text.replace("$", "").replace("\\mathdefault{", "").replace("}", "").replace("−", "-").strip()
    return bool(_NUMBER.match(t) or _POWER.match(t + "}" * text.count("{")) or _POWER.match(t))


def figure_problems(fig) -> list[str]:
    """The faults :func:`save_figure` refuses (see the module docstring); empty: none."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    box = fig.bbox
    problems = []
    suptitle = getattr(fig, "_suptitle", None)
    texts = [t for t in [suptitle, *fig.texts] if t is not None]
    for k, ax in enumerate(fig.axes):
        if not ax.get_visible() or not ax.axison:
            continue
        where = f"panel {k + 1} ({ax.get_title() or 'untitled'})"
        if not (ax.get_title() or ax.get_title("left") or (suptitle and suptitle.get_text())):
            problems.append(f"{where}: no title (and the figure has none)")
        for axis, name in ((ax.xaxis, "x"), (ax.yaxis, "y")):
            ticks = [t.get_text() for t in axis.get_ticklabels() if t.get_visible() and t.get_text()]
            text = axis.label.get_text()
            if ticks and all(_numeric(t) for t in ticks) and not (text and "(" in text and text.rstrip().endswith(")")):
                problems.append(f"{where}: the {name} axis shows numbers but its label {text!r} "
                                "names no quantity with its unit")
            texts.append(axis.label)
        texts += [ax.title, ax._left_title, ax._right_title]
        legend = ax.get_legend()
        if legend is not None:
            texts += [*legend.get_texts(), legend.get_title()]
    for t in texts:
        s = t.get_text()
        if not s or not t.get_visible():
            continue
        raw = RAW_NAME.search(s.replace("\n", " "))
        if raw:
            problems.append(f"text {s!r} shows the raw name {raw.group(0)!r}")
        e = t.get_window_extent(renderer)
        if e.x0 < box.x0 - 1 or e.x1 > box.x1 + 1 or e.y0 < box.y0 - 1 or e.y1 > box.y1 + 1:
            problems.append(f"text {s!r} is cut off (it reaches outside the image)")
    return problems


def save_figure(fig, path: str | Path, dpi: float | None = None) -> Path:
    """Check ``fig`` (:func:`figure_problems`), write it to ``path`` (its folder is created)
    and close it; a ``ValueError`` naming the file and the faults instead of a flawed image."""
    import matplotlib.pyplot as plt

    out = Path(path)
    try:
        if dpi is not None:
            fig.set_dpi(dpi)
        problems = figure_problems(fig)
        if problems:
            raise ValueError(f"figure {str(out)!r}: " + "; ".join(problems))
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out)
    finally:
        plt.close(fig)
    return out
