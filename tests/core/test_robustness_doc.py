"""docs/robustness.md is complete: at least 30 bad inputs, each naming a test that exists.

Row format (docs/robustness.md): ``| input | what the user sees | test |``. The test cell names
one or more tests as ```tests/<path>.py::test_name``` (a parametrized id ``test_x[param]`` names
``test_x``), or a bare ```test_name``` defined in one of the files named before it in the same
section (by an earlier row or cell, or the section's "Tests in `tests/...py`" sentence; the
nearest such file that has it), or a bare parameter id ```[param]``` of the row above's test, or
starts with "same": the row above's tests. Each named function must exist in its file (read with
ast, not imported).
"""

from __future__ import annotations

import ast
import re
from functools import lru_cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "robustness.md"

FILE = re.compile(r"`(tests/[\w/.-]+\.py)`")
REF = re.compile(r"^(?:(tests/[\w/.-]+\.py)::)?(test_\w+)(?:\[[^\]]*\])?$")


@lru_cache(maxsize=None)
def functions_in(relative: str) -> frozenset:
    """Names of the test functions defined in a test file (module level and in classes)."""
    tree = ast.parse((ROOT / relative).read_text(encoding="utf-8"))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name.startswith("test"):
            names.add(node.name)
    return frozenset(names)


def cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def parse(text: str):
    """[(section, line number, input cell, [(file, test)], problems [str])] of every table row."""
    rows = []
    section, named, header, previous = "", [], None, None
    for number, line in enumerate(text.splitlines(), 1):
        if line.startswith("#"):
            section, named, header, previous = line.lstrip("#").strip(), [], None, None
            continue
        if not line.startswith("|"):
            header = None if not line.strip() else header
            if header is None:
                named.extend(FILE.findall(line))   # "Tests in `tests/...py` unless named"
            continue
        parts = cells(line)
        if header is None:
            header, previous = [p.lower() for p in parts], None
            continue
        if set(line.replace("|", "").strip()) <= set("-: "):
            continue
        problems, refs = [], []
        if "test" not in header:
            rows.append((section, number, parts[0], [], ["the table has no test column"]))
            continue
        cell = parts[header.index("test")] if len(parts) == len(header) else ""
        if len(parts) != len(header):
            problems.append(f"{len(parts)} cells, the header has {len(header)}")
        if cell.lower().startswith("same"):
            if previous is None:
                problems.append("'same' in the first row of a table")
            else:
                refs.extend(previous)
        for token in re.findall(r"`([^`]*)`", cell):
            if re.fullmatch(r"\[[^\]]+\]", token):       # a parameter id of the row above's test
                if previous:
                    refs.append(previous[-1])
                else:
                    problems.append(f"`{token}`: a parameter id with no test in the row above")
                continue
            match = REF.match(token)
            if match is None:
                problems.append(f"`{token}` is not tests/<path>.py::test_name or test_name")
                continue
            path, name = match.groups()
            if path is not None:
                named.append(path)
                refs.append((path, name))
                continue
            having = [f for f in reversed(named) if (ROOT / f).is_file() and name in functions_in(f)]
            if having:
                refs.append((having[0], name))
            elif named:
                problems.append(f"{name} is in none of the files named before it in the section "
                                f"({', '.join(dict.fromkeys(named))})")
            else:
                problems.append(f"`{token}` names no file and no file is named before it in the section")
        if not refs and not problems:
            problems.append(f"names no test ({cell!r})")
        for path, name in refs:
            if not (ROOT / path).is_file():
                problems.append(f"{path} does not exist")
            elif name not in functions_in(path):
                problems.append(f"{path} has no function {name}")
        rows.append((section, number, parts[0], refs, problems))
        previous = refs or previous
    return rows


def test_every_row_names_a_test_that_exists():
    rows = parse(DOC.read_text(encoding="utf-8"))
    assert len(rows) >= 30, f"docs/robustness.md lists {len(rows)} bad inputs; issue #7 asks for at least 30"
    bad = [f"docs/robustness.md:{number} ({section}: {what[:50]}): {'; '.join(problems)}"
           for section, number, what, _, problems in rows if problems]
    assert not bad, "\n".join(bad)


def test_the_parser_finds_what_is_wrong(tmp_path):
    """The checker on a small table: a bare name resolves in the section's file, 'same' repeats,
    a missing function, a row without a test and a table without a test column are reported."""
    doc = ("## A\n\nTests in `tests/core/test_robustness_doc.py` unless named.\n\n"
           "| input | what the user sees | test |\n|---|---|---|\n"
           "| one | m | `test_the_parser_finds_what_is_wrong` |\n"
           "| two | m | same |\n"
           "| two b | m | `[param]` |\n"
           "| three | m | `tests/core/test_robustness_doc.py::test_every_row_names_a_test_that_exists[x]` |\n"
           "| four | m | `test_no_such_test` |\n"
           "| five | m | checked by reading the code |\n"
           "| six | m | `test_x.py::test_y` |\n\n"
           "## B\n\n| input | what the user sees |\n|---|---|\n| seven | m |\n")
    rows = parse(doc)
    assert [r[2] for r in rows] == ["one", "two", "two b", "three", "four", "five", "six", "seven"]
    assert rows[2][3] == rows[1][3] and not rows[2][4]
    del rows[2]
    here = "tests/core/test_robustness_doc.py"
    assert rows[1][3] == [(here, "test_the_parser_finds_what_is_wrong")] and not rows[1][4]
    assert rows[2][3] == [(here, "test_every_row_names_a_test_that_exists")] and not rows[2][4]
    assert rows[3][4] == [f"test_no_such_test is in none of the files named before it in the section ({here})"]
    assert rows[4][4] and "names no test" in rows[4][4][0]
    assert rows[5][4] and "is not tests/<path>.py::test_name" in rows[5][4][0]
    assert rows[6][4] == ["the table has no test column"]
