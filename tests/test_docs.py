"""The documentation stands alone and is current.

* No tracked text (every Markdown file, the TOML files, CITATION.cff, the notebook's
  Markdown cells, and the docstrings and comments of every tracked .py) refers to a file
  that is not in the repository: relative paths such as ``engine/horizon.py`` or
  ``docs/figures/paper_summary_metrics.png`` (resolved from the repository root or from
  the referring file's folder) and bare Markdown names such as ``README.md`` must name
  tracked files; paths under ``data/`` are run outputs and are not checked.  Notes kept
  outside the repository (the method, peer and design notes, a ``shared`` folder, the
  source tags of those notes, absolute paths) are refused outright.
* Every citation of a section of docs/method.md names a section that exists there.
* docs/fields.md is exactly the output of ``fptmpc fields --markdown``.
* CITATION.cff is valid YAML in the Citation File Format 1.2.0 layout, citing the paper.

Each failure lists every offending ``file:line`` with the text it found.
"""

from __future__ import annotations

import ast
import io
import json
import os
import re
import subprocess
import sys
import tokenize
from collections.abc import Iterator
from pathlib import Path, PurePosixPath

import pytest

from fptmpc.cli import main
from fptmpc.cli.fields import REGENERATE, field_rows, format_markdown, format_text

ROOT = Path(__file__).resolve().parents[1]

# --------------------------------------------------------------------------- tracked files


def _tracked_files() -> list[str]:
    """Repository-relative POSIX paths of the tracked files (git, else a directory walk
    that skips hidden folders, virtual environments and data/)."""
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True,
                             check=True, timeout=60).stdout
        files = [f for f in out.decode().split("\0") if f]
        if files:
            return [f for f in files if (ROOT / f).exists()]
    except (OSError, subprocess.SubprocessError):
        pass
    found = []
    for dirpath, dirnames, filenames in os.walk(ROOT):
        rel = Path(dirpath).relative_to(ROOT)
        dirnames[:] = [d for d in dirnames if not d.startswith(".") and d not in
                       ("__pycache__", "data", "build") and not d.endswith(".egg-info")]
        found += [(rel / f).as_posix() for f in filenames]
    return found


TRACKED = _tracked_files()
TRACKED_SET = set(TRACKED)
TRACKED_DIRS = {str(p) for f in TRACKED for p in PurePosixPath(f).parents}
TRACKED_NAMES = {PurePosixPath(f).name for f in TRACKED}


def _output_names() -> set[str]:
    """Bare Markdown names the product writes (string literals such as ``"summary.md"`` in
    the engine, studies and analysis code, docstrings excluded): docs may name them."""
    names = set()
    for rel in TRACKED:
        if not rel.endswith(".py") or rel.split("/")[0] not in ("engine", "studies", "analysis"):
            continue
        tree = ast.parse((ROOT / rel).read_text(encoding="utf-8"))
        docstrings = {id(n.body[0].value) for n in ast.walk(tree)
                      if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef,
                                        ast.AsyncFunctionDef))
                      and n.body and isinstance(n.body[0], ast.Expr)}
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) \
                    and id(node) not in docstrings \
                    and re.fullmatch(r"[\w-]+\.md", node.value):
                names.add(node.value)
    return names


OUTPUT_NAMES = _output_names()

# --------------------------------------------------------------------------- text sources

#: (line number, text) pieces of one file that are documentation
Lines = list[tuple[int, str]]


def _plain_lines(path: Path) -> Lines:
    return list(enumerate(path.read_text(encoding="utf-8").splitlines(), start=1))


def _python_doc_lines(path: Path) -> Lines:
    """Comments and docstrings of a Python file, with their line numbers."""
    source = path.read_text(encoding="utf-8")
    out: Lines = []
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            out.append((tok.start[0], tok.string))
    tree = ast.parse(source)
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value,
                                                                     ast.Constant) \
                    and isinstance(body[0].value.value, str):
                first = body[0].lineno
                out += [(first + i, line)
                        for i, line in enumerate(body[0].value.value.splitlines())]
    return out


def _notebook_markdown_lines(path: Path) -> Lines:
    """Markdown cells of a notebook; line numbers count the cells' lines in order."""
    nb = json.loads(path.read_text(encoding="utf-8"))
    out: Lines = []
    n = 0
    for cell in nb.get("cells", []):
        text = "".join(cell.get("source", []))
        for line in text.splitlines():
            n += 1
            if cell.get("cell_type") == "markdown":
                out.append((n, line))
    return out


def documentation() -> Iterator[tuple[str, Lines]]:
    """(repository path, documentation lines) of every tracked file that has them."""
    for rel in TRACKED:
        path = ROOT / rel
        if rel.endswith(".py"):
            yield rel, _python_doc_lines(path)
        elif rel.endswith(".ipynb"):
            yield rel, _notebook_markdown_lines(path)
        elif rel.endswith((".md", ".toml", ".cff")):
            yield rel, _plain_lines(path)


# --------------------------------------------------------------------------- reference scan

_URL = re.compile(r"\b[a-z][a-z0-9+.-]*://[^\s)>\]`'\"]+", re.I)
_EXT = r"(?:md|py|toml|ipynb|png|pdf|csv|h5|hdf5|cff|json|txt|yml|yaml|cfg|ini|sh|svg)"
#: a relative path with at least one folder, such as docs/method.md or ../README.md
_PATH = re.compile(r"(?<![\w./\\-])((?:\.{1,2}/)*[\w-]+(?:\.[\w-]+)*(?:/[\w.-]+)*/"
                   rf"[\w.-]*\.{_EXT})(?![\w/-])")
#: a bare Markdown file name: README.md
_BARE_MD = re.compile(r"(?<![\w./\\-])([\w-]+(?:\.[\w-]+)*\.md)(?![\w/-])")
#: notes that live outside the repository, however they are named
_OUTSIDE = [
    (re.compile(r"\b(?:METHOD|ANCHORS|DESIGN)(?:\.md\b|\s*§)"),
     "cites a note outside the repository (use docs/method.md or say it here)"),
    (re.compile(r"(?:\.\./)+shared\b|\bshared/seed\b|/work/"),
     "points into a folder outside the repository"),
    (re.compile(r"\[(?:SRC|PAPER|DERIVED|INFERRED|PROPOSED)\b[^\]]*\]|\bS[1-9]\b"),
     "carries a source tag of notes outside the repository"),
]


def _exists(ref: str, referrer: str) -> bool:
    ref = ref.split("#", 1)[0]
    for base in (PurePosixPath(""), PurePosixPath(referrer).parent):
        target = os.path.normpath((base / ref).as_posix())
        if target.startswith(".."):
            continue
        if target in TRACKED_SET or target in TRACKED_DIRS:
            return True
    return False


def _output_path(ref: str) -> bool:
    """Run outputs (the git-ignored data/ folder) and placeholders (``DIR/x.png``,
    ``docs/*.md``, ``<name>.h5``) are not repository files."""
    first = PurePosixPath(ref).parts[0]
    return first == "data" or (first.isupper() and first.isalpha()) \
        or any(c in ref for c in "*{}<>")


def find_bad_references() -> list[str]:
    """Every ``file:line: problem`` of the tracked documentation."""
    problems = []
    for rel, lines in documentation():
        for lineno, raw in lines:
            text = _URL.sub(" ", raw)
            where = f"{rel}:{lineno}"
            flagged: list[tuple[int, int]] = []
            for pattern, why in _OUTSIDE:
                for m in pattern.finditer(text):
                    problems.append(f"{where}: {why}: {m.group(0)!r}")
                    flagged.append(m.span())
            for pattern in (_PATH, _BARE_MD):
                for m in pattern.finditer(text):
                    ref = m.group(1)
                    if any(a < m.end(1) and m.start(1) < b for a, b in flagged):
                        continue  # already reported as a note outside the repository
                    flagged.append(m.span(1))
                    if _output_path(ref) or _exists(ref, rel) or (
                            pattern is _BARE_MD and ref in TRACKED_NAMES | OUTPUT_NAMES):
                        continue
                    problems.append(f"{where}: refers to {ref!r}, which is not in the "
                                    f"repository")
    return sorted(problems, key=lambda p: (p.split(":")[0], int(p.split(":")[1])))


def test_scanner_finds_each_kind_of_bad_reference(tmp_path, monkeypatch):
    """The scan itself: it flags what it must and passes what it must (a test that the
    real test can fail)."""
    text = "\n".join([
        "see engine/horizon.py and [the fields](fields.md)",   # 1 fine (fields.md in docs/)
        "see engine/nothing_here.py",                           # 2 missing file
        "as METHOD.md §1.6 says",                               # 3 outside note
        "ANCHORS §4.4 and ../shared/x",                         # 4 two outside references
        "output data/paper.h5 and https://example.org/a/b.md",  # 5 fine: output, URL
        "the missing NOWHERE_NOTES.md",                         # 6 missing bare name
        "source S5 says",                                       # 7 source tag
    ])
    doc = tmp_path / "doc.md"
    doc.write_text(text)
    monkeypatch.setattr(sys.modules[__name__], "documentation",
                        lambda: iter([("docs/probe.md", _plain_lines(doc))]))
    found = find_bad_references()
    lines = sorted(int(p.split(":")[1]) for p in found)
    assert lines == [2, 3, 4, 4, 6, 7], found


@pytest.mark.slow
def test_no_tracked_file_refers_to_a_file_outside_the_repository():
    assert len(TRACKED) > 20 and "docs/method.md" in TRACKED_SET
    problems = find_bad_references()
    assert not problems, ("references to files that are not in the repository "
                          f"({len(problems)}):\n" + "\n".join(problems))


# --------------------------------------------------------------------------- method.md sections

_SECTION_HEAD = re.compile(r"^#{1,6}\s+(\d+(?:\.\d+)*)\.?\s")
_SECTION_CITE = re.compile(r"method\.md\)?\s*§\s*(\d+(?:\.\d+)*)"
                           r"((?:\s*(?:,|and|–|-|to)\s*§?\s*\d+(?:\.\d+)*)*)")


def method_sections() -> set[str]:
    text = (ROOT / "docs" / "method.md").read_text(encoding="utf-8")
    return {m.group(1) for line in text.splitlines() if (m := _SECTION_HEAD.match(line))}


def test_method_md_sections_are_numbered():
    sections = method_sections()
    assert {"1", "2", "3", "4", "5", "6", "7"} <= sections, sorted(sections)


@pytest.mark.slow
def test_every_cited_method_section_exists():
    sections = method_sections()
    problems = []
    for rel, lines in documentation():
        for lineno, text in lines:
            for m in _SECTION_CITE.finditer(text):
                cited = [m.group(1)] + re.findall(r"\d+(?:\.\d+)*", m.group(2))
                for number in cited:
                    if number not in sections:
                        problems.append(f"{rel}:{lineno}: cites docs/method.md §{number}, "
                                        f"which has no such section")
    assert not problems, "\n".join(problems)


# --------------------------------------------------------------------------- field reference


@pytest.mark.slow
@pytest.mark.subprocess
def test_fields_md_is_current():
    """docs/fields.md must equal the output of `fptmpc fields --markdown`, run as a command
    in a fresh process (only the built-in plant kinds registered); regenerate it after a
    field changes."""
    res = subprocess.run([sys.executable, "-m", "fptmpc.cli", "fields", "--markdown"],
                         cwd=ROOT, capture_output=True, timeout=300,
                         env={**os.environ, "PYTHONIOENCODING": "utf-8"})
    assert res.returncode == 0, res.stderr.decode()
    out = res.stdout.decode("utf-8")
    doc = (ROOT / "docs" / "fields.md").read_text(encoding="utf-8")
    assert doc == out, (f"docs/fields.md is out of date with the code's field metadata; "
                        f"regenerate it with:  {REGENERATE}")


def test_fields_lists_every_field_with_its_metadata(capsys):
    from fptmpc.engine.config import describe_fields, field_paths

    assert main(["fields"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    for path in field_paths():
        row = next((ln for ln in lines if ln.split()[:1] == [path]), None)
        assert row is not None, f"{path} missing from `fptmpc fields`"
    info = {f.path: f for f in describe_fields()}
    row = next(ln for ln in lines if ln.startswith("cost.A_x "))
    assert row.split()[:6] == ["cost.A_x", "float", "0.1", "m", ">", "0"]
    assert info["cost.A_x"].doc in row and "yes" in row.split()
    row = next(ln for ln in lines if ln.startswith("controller.adaptive "))
    assert row.split()[:3] == ["controller.adaptive", "bool", "true"]
    # plant parameters with the scenario default of each role (Table 1's three columns)
    m_row = next(ln for ln in lines if ln.startswith("m ") and "approximate" in ln)
    assert "exact 1.0, approximate 1.2, generator 0.9" in m_row and "kg" in m_row


def test_fields_markdown_has_one_row_per_field():
    from fptmpc.engine.config import describe_fields

    md = format_markdown(field_rows())
    rows = [ln for ln in md.splitlines() if ln.startswith("| `")]
    assert len(rows) == len(describe_fields())
    assert "| `solver.kappa` | float | `1.0` |  | (0, 2) |  | safety factor" in md
    assert "| `exact.u_max` | float | `inf` | N | a number or ±inf (or a list, one per input); " \
        "> u_min; a list has one entry per input (d) |" in md


def test_fields_filter_and_bad_pattern(capsys):
    assert main(["fields", "solver.phi"]) == 0
    out = capsys.readouterr().out
    assert [ln.split()[0] for ln in out.splitlines()[1:]] == ["solver.phi", "solver.phi_gain"]
    assert main(["fields", "no-such-field"]) == 2
    assert "no field path contains no-such-field" in capsys.readouterr().err
    assert format_text(field_rows(["params.mu"])).count("\n") == 3  # heading, header, mu


def test_fields_json_round_trips(capsys):
    assert main(["fields", "--json", "cost.w"]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert row["path"] == "cost.w" and row["default"] == "1e-06" and row["paper"] is True


# --------------------------------------------------------------------------- citation


def test_citation_cff_is_valid():
    import yaml

    data = yaml.safe_load((ROOT / "CITATION.cff").read_text(encoding="utf-8"))
    assert data["cff-version"] == "1.2.0"
    assert data["type"] == "software" and data["title"] and data["message"]
    assert data["version"] == _project_version()
    assert data["authors"] and all("name" in a or "family-names" in a for a in data["authors"])
    (paper,) = [r for r in data["references"] if r["type"] == "article"]
    assert paper["title"] == ("Iterative Solution in Adaptive Model Predictive Control by "
                              "Using Fixed-Point Transformation Method")
    assert [a["family-names"] for a in paper["authors"]] == ["Khan", "Tar", "Rudas", "Eigner"]


def _project_version() -> str:
    import tomllib

    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
