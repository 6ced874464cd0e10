"""One reproduce script per published table or figure: every script of experiments/ stands once in
docs/reproduce.md, and the page its row names (the page that quotes its output) names it too."""

import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
PAGE = DOCS / "reproduce.md"
LINK = re.compile(r"\[[^\]]*\]\(([^)]+)\)")


def _rows():
    """{script path relative to experiments/: (quoted-in page, results file or None)} of the table."""
    rows = {}
    for line in PAGE.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 4 or not re.fullmatch(r"`[\w/]+\.py`", cells[0]):
            continue
        script = cells[0].strip("`")
        assert script not in rows, f"{script} stands twice in docs/reproduce.md"
        (quoted,) = LINK.findall(cells[2])
        results = LINK.findall(cells[3])
        rows[script] = ((DOCS / quoted).resolve(), (DOCS / results[0]).resolve() if results else None)
    return rows


def _scripts():
    exp = ROOT / "experiments"
    return {str(p.relative_to(exp)) for p in [*exp.glob("*.py"), *exp.glob("examples/*.py")]}


def test_every_experiment_script_stands_once_in_the_reproduce_table():
    rows = _rows()
    assert set(rows) == _scripts(), (
        f"not in docs/reproduce.md: {sorted(_scripts() - set(rows))}; no such script: {sorted(set(rows) - _scripts())}"
    )


def _names(text, script):
    """Whether ``text`` names the script: its file name or its stem as a word (a benchmark's section)."""
    return re.search(rf"\b{re.escape(pathlib.Path(script).stem)}(\.py)?\b", text) is not None


def test_the_page_that_quotes_a_script_names_it():
    missing = []
    for script, (page, results) in _rows().items():
        assert page.exists(), f"{script}: {page} does not exist"
        assert results is None or results.exists(), f"{script}: {results} does not exist"
        if not _names(page.read_text(), script):
            missing.append(f"{script}: {page.relative_to(ROOT)}")
    assert not missing, "\n".join(missing)


def test_every_script_is_named_in_docs_outside_the_table():
    # the table alone would name every script; a page that quotes a script's output names it as well
    text = "\n".join(p.read_text() for p in DOCS.glob("*.md") if p != PAGE)
    text += (ROOT / "experiments" / "BENCHMARKS.md").read_text()
    unnamed = sorted(s for s in _scripts() if not _names(text, s))
    assert not unnamed, unnamed
