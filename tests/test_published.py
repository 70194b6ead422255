"""The published numbers against paper.tex, and the table renderer's layout, bold rule and compare form."""
from __future__ import annotations

import math
import re
from pathlib import Path

import pandas as pd
import pytest

from cbev.errors import DataError
from cbev.report.published import COLUMNS, DEFAULT_PATH, KEY, VOCABULARY, load_published
from cbev.report.table_specs import CELL_FIELDS, TABLES, table_spec
from cbev.report.tables import (OURS_SUFFIX, PAPER_SUFFIX, PUBLISHED_SUFFIX, render_compare,
                                render_table, write_table)

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO.parent / "shared" / "paper" / "paper.tex"
NUMBER = re.compile(r"^\d+(?:\.\d+)?$")


# --- a small reader of LaTeX tabulars (the paper's and ours) -------------------------------

def _unwrap(text: str, command: str, keep: int) -> str:
    """Replace \\command{a}{b}... by its argument number `keep` (1-based), innermost first."""
    nargs = {"textbf": 1, "multicolumn": 3}[command]
    pattern = re.compile(r"\\" + command + r"".join([r"\{([^{}]*)\}"] * nargs))
    while True:
        new = pattern.sub(lambda m: m.group(keep), text)
        if new == text:
            return new
        text = new


def clean_cell(cell: str, label: bool = False) -> str:
    """The text of a cell without LaTeX markup; a value's 'm' unit suffix is dropped."""
    cell = re.sub(r"\\cite\{[^}]*\}", "", cell)
    cell = _unwrap(cell, "textbf", 1)
    cell = _unwrap(cell, "multicolumn", 3)
    for old, new in ((r"$^\circ$", ""), (r"$^\dagger$", "†"), (r"$\dagger$", "†"),
                     (r"$\rightarrow$", "→"), (r"\%", "%"), (r"\spacing", ""), (r"\quad", ""),
                     ("(ours)", ""), ("$", "")):
        cell = cell.replace(old, new)
    cell = " ".join(cell.split())
    number = None if label else re.fullmatch(r"(\d+(?:\.\d+)?)m", cell)
    return number.group(1) if number else cell


def tabular_body(tex: str) -> list[tuple[str, list[str]]]:
    """Body rows (after the first \\hline or \\midrule) of the first tabular in `tex`: (label, cells)."""
    start = tex.index(r"\begin{tabular}")
    end = tex.index(r"\end{tabular}", start)
    content = tex[start:end]
    content = content[content.index("}", content.index("}") + 1) + 1:]   # drop \begin{tabular}{spec}
    content = "\n".join(re.sub(r"(?<!\\)%.*$", "", line) for line in content.splitlines())
    content = re.split(r"\\hline|\\midrule", content, maxsplit=1)[1]
    rows = []
    for chunk in content.split(r"\\"):
        chunk = re.sub(r"\\(hline|hdashline|bottomrule|addlinespace)|\\cmidrule\([a-z]*\)\{[^}]*\}", "", chunk)
        if not chunk.strip():
            continue
        label, *cells = chunk.split("&")
        rows.append((clean_cell(label, label=True), [clean_cell(c) for c in cells]))
    return rows


def paper_table(paper_text: str, label: str) -> list[tuple[str, list[str]]]:
    at = paper_text.index(rf"\label{{{label}}}")
    return tabular_body(paper_text[at:])


def markdown_body(markdown: str) -> list[tuple[str, list[str]]]:
    lines = [line for line in markdown.splitlines() if line.startswith("|")][2:]
    rows = []
    for line in lines:
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        rows.append((cells[0], cells[1:]))
    return rows


def unbold(cell: str) -> str:
    """A Markdown cell's text: bold markers stripped, escaped '*' restored."""
    cell = cell[2:-2] if cell.startswith("**") and cell.endswith("**") and len(cell) > 4 else cell
    return cell.replace("\\*", "*")


def is_group(cells: list[str]) -> bool:
    return all(c == "" for c in cells)


@pytest.fixture(scope="module")
def paper_text() -> str:
    if not PAPER.exists():
        pytest.skip(f"{PAPER} is absent")
    return PAPER.read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def published() -> pd.DataFrame:
    return load_published()


# --- (a) schema -------------------------------------------------------------------------

def test_schema_and_unique_keys(published: pd.DataFrame) -> None:
    header = DEFAULT_PATH.read_text(encoding="utf-8").splitlines()[0]
    assert header == ",".join(COLUMNS)
    assert not published.duplicated(list(KEY)).any()
    for name, allowed in VOCABULARY.items():
        assert set(published[name].astype(str)) <= allowed, name
    assert set(published["table"]) == set(range(1, 8))
    assert published["value"].notna().all()


def test_every_published_row_is_a_cell_of_its_table(published: pd.DataFrame) -> None:
    for number, spec in TABLES.items():
        cells = {tuple(key[n] for n in CELL_FIELDS) for _, _, _, key in spec.cells()}
        rows = published[published["table"] == number]
        keys = set(rows.loc[:, list(CELL_FIELDS)].itertuples(index=False, name=None))
        assert keys <= cells, (number, sorted(keys - cells)[:3])


@pytest.mark.parametrize("text, line, key", [
    ("table,method,dataset,split,orientation,variant,metric,value\n"
     "1,cbev,vigor,same,known,,r1,87.49\n1,cbev,vigor,same,known,,r1,87.5\n", 3, "1,cbev,vigor,same,known,,r1"),
    ("table,method,dataset,split,orientation,variant,metric,value\n"
     "1,cbev,vigor,same,known,,r1,87.49\n1,CBEV,vigor,same,known,,r5,97.65\n", 3, "method"),
    ("table,method,dataset,split,orientation,variant,metric,value\n"
     "1,cbev,vigor,same,known,,r1,87.49%\n", 2, "value"),
    ("table,method,dataset,split,orientation,variant,metric,value\n"
     "1,cbev,vigor,same,known,,r1,187.49\n", 2, "value"),
    ("table,method,dataset,split,orientation,variant,metric,value\n"
     "5,data,vigor,same,known,,min_side_train_m,64.3\n", 2, "orientation"),
    ("table,method,dataset,split,variant,orientation,metric,value\n", 1, None),
])
def test_bad_published_rows_name_line_and_key(tmp_path: Path, text: str, line: int, key: str | None) -> None:
    path = tmp_path / "published.csv"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(DataError) as caught:
        load_published(path)
    assert caught.value.path == str(path)
    assert caught.value.line == line
    assert caught.value.key == key


# --- (b), (c): the rendered tables reproduce the paper's tabulars cell by cell ---------------

@pytest.mark.parametrize("number", sorted(TABLES))
def test_rendered_table_matches_paper(paper_text: str, published: pd.DataFrame, number: int) -> None:
    spec = table_spec(number)
    paper = paper_table(paper_text, spec.paper_label)
    markdown, latex = render_table(number, None, published)
    ours_md = [(unbold(label), [unbold(c) for c in cells]) for label, cells in markdown_body(markdown)]
    ours_tex = tabular_body(latex)
    for rendered in (ours_md, ours_tex):
        assert len(rendered) == len(paper)
        for (p_label, p_cells), (r_label, r_cells) in zip(paper, rendered):
            assert r_label == p_label
            if is_group(p_cells):
                assert r_cells == [] or is_group(r_cells), p_label
            else:
                assert r_cells == p_cells, p_label


@pytest.mark.parametrize("number", sorted(TABLES))
def test_cell_count_equals_numeric_cells_of_paper(paper_text: str, published: pd.DataFrame, number: int) -> None:
    paper = paper_table(paper_text, table_spec(number).paper_label)
    numeric = sum(bool(NUMBER.match(c)) for _, cells in paper for c in cells)
    assert numeric > 0
    assert int((published["table"] == number).sum()) == numeric


# --- (d) bold: the best value per column of each scope, ties included -----------------------

def _assert_bold_rule(number: int, markdown: str) -> int:
    spec = table_spec(number)
    rows = markdown_body(markdown)
    segments: list[list[list[str]]] = [[]]
    for _, cells in rows:
        if is_group(cells):
            if spec.bold_scope == "group" and segments[-1]:
                segments.append([])
        else:
            segments[-1].append(cells)
    checked = 0
    for j, column in enumerate(spec.columns):
        better = column.metric.higher_is_better
        for segment in segments:
            values = [(float(unbold(r[j])), r[j].startswith("**")) for r in segment if unbold(r[j]) != "-"]
            if spec.bold_scope == "none" or better is None or len(values) < 2:
                assert not any(bold for _, bold in values)
                continue
            best = (max if better else min)(v for v, _ in values)
            assert [bold for _, bold in values] == [v == best for v, _ in values], (number, column.header)
            checked += 1
    return checked


@pytest.mark.parametrize("number", sorted(TABLES))
def test_bold_marks_best_per_column(published: pd.DataFrame, number: int) -> None:
    markdown, latex = render_table(number, None, published)
    checked = _assert_bold_rule(number, markdown)
    assert (checked > 0) == (table_spec(number).bold_scope != "none")
    assert (r"\textbf{" in latex.split(r"\midrule", 1)[1].replace(r"\multicolumn", "")) == \
        ("**" in "".join(c for _, cells in markdown_body(markdown) for c in cells))


# --- our results beside the paper's ---------------------------------------------------------

def _ours_from_paper(published: pd.DataFrame, shift: float) -> pd.DataFrame:
    """Our rows: the paper's own numbers plus `shift`, under the default variant '' where the
    spec accepts it, with an extra protocol column the renderer ignores."""
    own = published[published["method"].isin(["baseline", "cbev", "data"])].copy()
    fallback = {"stride8", "prior", "k100", "mindist0"}
    own = own[~own["variant"].isin(fallback)]
    own["value"] = own["value"] + shift
    own["r1p_rule"] = "floor"
    return own.drop(columns="table").drop_duplicates(list(CELL_FIELDS))


def test_table_with_ours_shows_paper_and_measured_rows(published: pd.DataFrame) -> None:
    ours = _ours_from_paper(published, 0.5)
    markdown, latex = render_table(1, ours, published)
    rows: dict[str, list[str]] = {}
    for label, cells in markdown_body(markdown):   # first occurrence: the known-orientation group
        rows.setdefault(label, [unbold(c) for c in cells])
    assert rows["Sample4Geo" + PUBLISHED_SUFFIX][0] == "77.86"
    assert rows["C-BEV" + PAPER_SUFFIX][:2] == ["87.49", "97.65"]
    assert rows["C-BEV" + OURS_SUFFIX][:2] == ["87.99", "98.15"]
    assert rows["Baseline" + OURS_SUFFIX][0] == "78.75"
    assert r"\bottomrule" in latex and r"\toprule" in latex
    _assert_bold_rule(1, markdown)


def test_default_variant_fills_the_rows_of_the_default_configuration(published: pd.DataFrame) -> None:
    ours = _ours_from_paper(published, 0.0)
    ours = ours[~((ours["method"] == "cbev") & (ours["variant"] == "stride4"))]
    markdown, _ = render_table(3, ours, published)
    rows = {label: [unbold(c) for c in cells] for label, cells in markdown_body(markdown)}
    # Table 3's "Stride 8", "With" and "k=100" are the default C-BEV run: 87.49 from variant ''.
    for label in ("Stride 8", "With", "k=100"):
        assert rows[label + OURS_SUFFIX] == ["87.49", "97.65", "80.01", "92.02"]
    assert rows["Stride 4" + OURS_SUFFIX] == ["-"] * 4
    assert rows["Stride 16" + OURS_SUFFIX] == rows["Stride 16" + PAPER_SUFFIX]


def test_compare_gives_ours_paper_and_difference(published: pd.DataFrame) -> None:
    ours = _ours_from_paper(published, -1.25)
    ours = ours[~((ours["method"] == "baseline") & (ours["orientation"] == "unknown"))]
    markdown, frame = render_compare(1, ours, published)
    assert list(frame.columns[:5]) == ["row", "column", "ours", "paper", "diff"]
    assert len(frame) == 2 * 8 + 2 * 8   # Baseline and C-BEV, known and unknown, 8 columns
    measured = frame.dropna(subset=["ours"])
    assert len(measured) == 24
    assert (measured["diff"] - -1.25).abs().max() < 1e-9
    assert frame["ours"].isna().sum() == 8
    first = frame.iloc[0]
    assert (first["row"], first["column"], first["paper"]) == ("Known orientation / Baseline", "Same-area / R@1", 78.25)
    assert "| Unknown orientation / Baseline " in markdown and "-1.25" in markdown


def test_compare_table5_uses_data_rows(published: pd.DataFrame) -> None:
    ours = pd.DataFrame({"dataset": ["vigor"], "split": ["cross"], "orientation": [math.nan],
                         "method": ["data"], "variant": [""], "metric": ["max_side_test_m"],
                         "value": [75.31]})
    _, frame = render_compare(5, ours, published)
    assert len(frame) == 28
    hit = frame.dropna(subset=["ours"])
    assert list(hit["row"]) == ["VIGOR cross-area"] and round(float(hit["diff"].iloc[0]), 2) == 0.01


def test_conflicting_results_for_one_cell_are_refused(published: pd.DataFrame) -> None:
    ours = pd.DataFrame({"dataset": ["vigor"] * 2, "split": ["same"] * 2, "orientation": ["known"] * 2,
                         "method": ["cbev"] * 2, "variant": [""] * 2, "metric": ["r1p"] * 2,
                         "value": [99.1, 99.3], "r1p_rule": ["floor", "official"]})
    with pytest.raises(DataError, match="different results"):
        render_table(1, ours, published)
    with pytest.raises(DataError) as caught:
        render_table(1, ours.drop(columns="metric"), published)
    assert caught.value.key == "metric"


def test_write_table_writes_markdown_and_latex(tmp_path: Path, published: pd.DataFrame) -> None:
    md_path, tex_path = write_table(7, None, published, tmp_path / "tables")
    assert (md_path.name, tex_path.name) == ("table7.md", "table7.tex")
    markdown, latex = render_table(7, None, published)
    assert md_path.read_text(encoding="utf-8") == markdown
    assert tex_path.read_text(encoding="utf-8") == latex
    assert sorted(p.name for p in md_path.parent.iterdir()) == ["table7.md", "table7.tex"]
