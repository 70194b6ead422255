"""Render the paper's tables 1-7 (Markdown and LaTeX booktabs), alone or beside our results.

Without our results a table is the paper's table: its rows and columns in the paper's order.
With them, each of the paper's own rows (baseline, C-BEV, dataset facts) appears twice, as
"X (paper)" and "X (ours, measured)", and other works' rows are marked "(published)".
Bold marks the best value per column (max for recall, min for errors), compared at the
printed precision, within each row group or the whole table as the spec says, and only where
at least two values compete. Missing values print as '-'.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
from tabulate import tabulate

from cbev.errors import DataError
from cbev.io import write_text
from cbev.report.table_specs import CELL_FIELDS, Column, TableSpec, cell_key, table_spec
from cbev.results import KEY_COLUMNS

OURS_COLUMNS = (*KEY_COLUMNS, "value")
COMPARE_COLUMNS = ("row", "column", "ours", "paper", "diff")
MISSING = "-"

PAPER_SUFFIX = " (paper)"
OURS_SUFFIX = " (ours, measured)"
PUBLISHED_SUFFIX = " (published)"
LEGEND = ("(paper): the paper's numbers for its own method or data; (ours, measured): this suite's "
          "results; (published): numbers the paper quotes from other works.")

_TEX = {"\\": r"\textbackslash{}", "%": r"\%", "&": r"\&", "_": r"\_", "#": r"\#",
        "$": r"\$", "{": r"\{", "}": r"\}", "†": r"$^\dagger$", "→": r"$\rightarrow$",
        "°": r"$^\circ$", "±": r"$\pm$"}

Key = tuple[str, ...]


def _synthetic(ours: pd.DataFrame | None) -> bool:
    return ours is not None and "data_source" in ours and (ours["data_source"] == "synthetic").any()


def _ours_suffix(ours: pd.DataFrame | None) -> str:
    """Our rows say what they were measured on: never let a synthetic number pass for a real one."""
    return " (ours, synthetic data)" if _synthetic(ours) else OURS_SUFFIX


def _legend(ours: pd.DataFrame | None) -> str:
    if not _synthetic(ours):
        return LEGEND
    flavours = sorted(set(ours["flavour"])) if "flavour" in ours else []
    return (LEGEND.replace("(ours, measured)", "(ours, synthetic data)") +
            " Our rows were measured on the embedded synthetic world"
            + (f" (config flavour {', '.join(flavours)})" if flavours else "")
            + ", not on the real datasets: compare their trends with the paper's, not their values.")


@dataclass
class _Line:
    """One body row of a rendered table: a group header (values None) or a data row."""
    label: str
    values: list[float | None] | None
    group: int
    block: int
    indent: bool
    stds: list[float | None] | None = None  # across seeds, shown as "mean ± std"


def _published_map(published: pd.DataFrame, number: int) -> dict[Key, float]:
    missing = [c for c in ("table", *CELL_FIELDS, "value") if c not in published.columns]
    if missing:
        raise DataError(f"published numbers lack columns {missing}", key=",".join(missing))
    frame = published[published["table"].astype(int) == number]
    keys = frame.loc[:, list(CELL_FIELDS)].astype(object).fillna("").astype(str).itertuples(index=False, name=None)
    return dict(zip(keys, frame["value"].astype(float)))


def _ours_map(ours: pd.DataFrame) -> dict[Key, list[float]]:
    missing = [c for c in OURS_COLUMNS if c not in ours.columns]
    if missing:
        raise DataError(f"our results lack columns {missing}", key=",".join(missing))
    keys = ours.loc[:, list(CELL_FIELDS)].astype(object).fillna("").astype(str).itertuples(index=False, name=None)
    found: dict[Key, list[float]] = {}
    for key, value in zip(keys, pd.to_numeric(ours["value"], errors="coerce")):
        if not math.isnan(value):
            found.setdefault(key, []).append(float(value))
    return found


def _ours_value(found: dict[Key, list[float]], key: dict[str, str], variants: tuple[str, ...]) -> float | None:
    """Our value for a cell: the first accepted variant present; several distinct values are an error."""
    for variant in variants:
        lookup = tuple(variant if name == "variant" else key[name] for name in CELL_FIELDS)
        values = found.get(lookup)
        if values:
            if len(set(values)) > 1:
                raise DataError(f"{len(values)} different results for one table cell; "
                                "select one protocol / run before rendering", key=",".join(lookup))
            return values[0]
    return None


def _std_map(ours: pd.DataFrame | None) -> dict[Key, float]:
    """Standard deviation across seeds of each of our cells (rows aggregated by `cbev collect`)."""
    if ours is None or "value_std" not in ours:
        return {}
    std = pd.to_numeric(ours["value_std"], errors="coerce")
    keys = ours.loc[:, list(CELL_FIELDS)].astype(object).fillna("").astype(str).itertuples(index=False, name=None)
    return {k: float(v) for k, v in zip(keys, std) if not math.isnan(v)}


def _ours_std(stds: dict[Key, float], key: dict[str, str], variants: tuple[str, ...]) -> float | None:
    for variant in variants:
        lookup = tuple(variant if name == "variant" else key[name] for name in CELL_FIELDS)
        if lookup in stds:
            return stds[lookup]
    return None


def _layout(spec: TableSpec, ours: pd.DataFrame | None, published: pd.DataFrame) -> list[_Line]:
    pub = _published_map(published, spec.number)
    found = None if ours is None else _ours_map(ours)
    stds = _std_map(ours)
    lines: list[_Line] = []
    for gi, group in enumerate(spec.groups):
        if group.label:
            lines.append(_Line(group.label, None, gi, 0, False))
        for row in group.rows:
            keys = [cell_key(group, row, column) for column in spec.columns]
            paper = [pub.get(tuple(k[name] for name in CELL_FIELDS)) for k in keys]
            indent = bool(group.label)
            if found is None:
                lines.append(_Line(row.label, paper, gi, row.block, indent))
            elif row.own:
                lines.append(_Line(row.label + PAPER_SUFFIX, paper, gi, row.block, indent))
                measured = [_ours_value(found, k, row.accepted_variants) for k in keys]
                spread = [_ours_std(stds, k, row.accepted_variants) for k in keys] if stds else None
                lines.append(_Line(row.label + _ours_suffix(ours), measured, gi, row.block, indent, spread))
            else:
                lines.append(_Line(row.label + PUBLISHED_SUFFIX, paper, gi, row.block, indent))
    return lines


def _format(value: float | None, column: Column, std: float | None = None) -> str:
    if value is None:
        return MISSING
    text = f"{value:.{column.metric.decimals}f}"
    return text if std is None else f"{text} ± {std:.{column.metric.decimals}f}"


def _bold_mask(spec: TableSpec, lines: list[_Line]) -> list[list[bool]]:
    """bold[i][j]: line i's value in column j is the best of its scope (ties all bold)."""
    mask = [[False] * len(spec.columns) for _ in lines]
    if spec.bold_scope == "none":
        return mask
    for j, column in enumerate(spec.columns):
        better = column.metric.higher_is_better
        if better is None:
            continue
        scopes: dict[int, list[tuple[int, float]]] = {}
        for i, line in enumerate(lines):
            if line.values is not None and line.values[j] is not None:
                scope = line.group if spec.bold_scope == "group" else 0
                scopes.setdefault(scope, []).append((i, round(line.values[j], column.metric.decimals)))
        for members in scopes.values():
            if len(members) < 2:
                continue
            best = (max if better else min)(v for _, v in members)
            for i, v in members:
                mask[i][j] = v == best
    return mask


def _tex(text: str) -> str:
    return "".join(_TEX.get(ch, ch) for ch in text)


def _md(text: str) -> str:
    """Markdown-escape a label: '*' (Baseline*, Unsupervised*) is literal, '|' would split a cell."""
    return text.replace("*", r"\*").replace("|", r"\|")


def _caption(spec: TableSpec, ours: pd.DataFrame | None) -> str:
    text = f"**Table {spec.number}.** {spec.title}"
    if ours is not None:
        text += f"\n\n{_legend(ours)}"
    return text


def _markdown(spec: TableSpec, lines: list[_Line], bold: list[list[bool]], ours) -> str:
    headers = [_md(spec.stub)] + [_md(" / ".join(column.header)) for column in spec.columns]
    body = []
    for line, marks in zip(lines, bold):
        if line.values is None:
            body.append([f"**{_md(line.label)}**"] + [""] * len(spec.columns))
            continue
        cells = [_format(v, c, sd) for v, c, sd in zip(line.values, spec.columns,
                                                        line.stds or [None] * len(spec.columns))]
        body.append([_md(line.label)] + [f"**{s}**" if m else s for s, m in zip(cells, marks)])
    table = tabulate(body, headers=headers, tablefmt="github", disable_numparse=True,
                     colalign=("left",) + ("right",) * len(spec.columns))
    return f"{_caption(spec, ours)}\n\n{table}\n"


def _latex_header(spec: TableSpec) -> list[str]:
    columns = spec.columns
    depth = max(len(c.header) for c in columns)
    headers = [("",) * (depth - len(c.header)) + c.header for c in columns]
    out = []
    for level in range(depth):
        last = level == depth - 1
        spans: list[tuple[int, int, str]] = []   # first, last column (0-based), label
        for j, header in enumerate(headers):
            if spans and not last and headers[spans[-1][0]][: level + 1] == header[: level + 1]:
                spans[-1] = (spans[-1][0], j, spans[-1][2])
            else:
                spans.append((j, j, header[level]))
        cells = [_tex(spec.stub) if last else ""]
        for first, end, label in spans:
            width = end - first + 1
            cells.append(_tex(label) if width == 1 else rf"\multicolumn{{{width}}}{{c}}{{{_tex(label)}}}")
        row = " & ".join(cells) + r" \\"
        if not last:
            rules = [rf"\cmidrule(lr){{{first + 2}-{end + 2}}}" for first, end, label in spans if label]
            row += " " + " ".join(rules) if rules else ""
        out.append(row)
    return out


def _latex(spec: TableSpec, lines: list[_Line], bold: list[list[bool]], ours) -> str:
    n = len(spec.columns)
    out = [f"% Table {spec.number}: {spec.title}"]
    if ours is not None:
        out.append(f"% {_legend(ours)}")
    out += [rf"\begin{{tabular}}{{l{'c' * n}}}", r"\toprule", *_latex_header(spec), r"\midrule"]
    previous: _Line | None = None
    for line, marks in zip(lines, bold):
        if previous is not None:
            if line.group != previous.group:
                out.append(r"\addlinespace")
            elif line.block != previous.block:
                out.append(rf"\cmidrule(lr){{1-{n + 1}}}")
        previous = line
        if line.values is None:
            out.append(rf"\multicolumn{{{n + 1}}}{{l}}{{\textbf{{{_tex(line.label)}}}}} \\")
            continue
        cells = [_tex(_format(v, c, sd)) for v, c, sd in zip(line.values, spec.columns,
                                                              line.stds or [None] * len(spec.columns))]
        cells = [rf"\textbf{{{s}}}" if m else s for s, m in zip(cells, marks)]
        label = (r"\quad " if line.indent else "") + _tex(line.label)
        out.append(" & ".join([label] + cells) + r" \\")
    out += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(out) + "\n"


def render_table(number: int, ours: pd.DataFrame | None, published: pd.DataFrame) -> tuple[str, str]:
    """Table `number` as (Markdown, LaTeX booktabs); `ours` None renders the paper's table."""
    spec = table_spec(number)
    lines = _layout(spec, ours, published)
    bold = _bold_mask(spec, lines)
    return _markdown(spec, lines, bold, ours), _latex(spec, lines, bold, ours)


def compare_frame(number: int, ours: pd.DataFrame | None, published: pd.DataFrame) -> pd.DataFrame:
    """One row per cell of the paper's own rows: row, column, ours, paper, diff (= ours - paper),
    then the cell's key (table, method, dataset, split, orientation, variant, metric) and
    higher_is_better; NaN where a value is missing."""
    spec = table_spec(number)
    pub = _published_map(published, number)
    found = {} if ours is None else _ours_map(ours)
    records = []
    for group, row, column, key in spec.cells():
        if not row.own:
            continue
        paper = pub.get(tuple(key[name] for name in CELL_FIELDS))
        measured = _ours_value(found, key, row.accepted_variants)
        if paper is None and measured is None:
            continue
        records.append({
            "row": f"{group.label} / {row.label}" if group.label else row.label,
            "column": " / ".join(column.header),
            "ours": math.nan if measured is None else measured,
            "paper": math.nan if paper is None else paper,
            "diff": math.nan if measured is None or paper is None else measured - paper,
            "table": number, **key,
            "higher_is_better": column.metric.higher_is_better,
        })
    columns = list(COMPARE_COLUMNS) + ["table", *CELL_FIELDS, "higher_is_better"]
    return pd.DataFrame.from_records(records, columns=columns)


def render_compare(number: int, ours: pd.DataFrame | None, published: pd.DataFrame) -> tuple[str, pd.DataFrame]:
    """Our numbers beside the paper's for its own rows, as (Markdown, frame); see compare_frame."""
    spec = table_spec(number)
    frame = compare_frame(number, ours, published)
    decimals = {name: column.metric.decimals for column in spec.columns for name in [column.key["metric"]]}

    def fmt(value: float, places: int, sign: bool = False) -> str:
        return MISSING if math.isnan(value) else f"{value:{'+' if sign else ''}.{places}f}"

    body = [[_md(r.row), _md(r.column), fmt(r.ours, decimals[r.metric]), fmt(r.paper, decimals[r.metric]),
             fmt(r.diff, decimals[r.metric], sign=True)] for r in frame.itertuples(index=False)]
    table = tabulate(body, headers=list(COMPARE_COLUMNS), tablefmt="github", disable_numparse=True,
                     colalign=("left", "left", "right", "right", "right"))
    text = f"**Table {number}, ours vs paper.** {spec.title} diff = ours - paper.\n\n{table}\n"
    return text, frame


def write_table(number: int, ours: pd.DataFrame | None, published: pd.DataFrame,
                out_dir: str | Path) -> tuple[Path, Path]:
    """Write tableN.md and tableN.tex into `out_dir` (each complete or absent); return their paths."""
    markdown, latex = render_table(number, ours, published)
    out_dir = Path(out_dir)
    md_path, tex_path = out_dir / f"table{number}.md", out_dir / f"table{number}.tex"
    write_text(md_path, markdown)
    write_text(tex_path, latex)
    return md_path, tex_path
