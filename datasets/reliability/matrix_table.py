"""Run the bad-input matrix and write its figures into docs/reliability.md.

    python datasets/reliability/matrix_table.py docs/reliability.md

Runs ``pytest tests/cli/test_matrix.py`` with a JUnit report, counts the cases and
the clean one-line errors by command, and replaces the part of the page between the
``<!-- matrix:start -->`` and ``<!-- matrix:end -->`` markers with the table.
"""

from __future__ import annotations

import re
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
START, END = "<!-- matrix:start -->", "<!-- matrix:end -->"


def command_of(test_name: str, argv_by_id: dict[str, tuple[str, ...]]) -> tuple[str, str]:
    """(the vmj command a matrix case runs, what it promises), from its test id."""
    from tests.cli.test_matrix import READERS

    if test_name in UNPARAMETRIZED:
        return UNPARAMETRIZED[test_name]
    m = re.match(r"(\w+)\[(.*)\]$", test_name)
    if m is None:
        return "(whole matrix)", "error"
    func, case_id = m.groups()
    if func == "test_bad_input":
        command = argv_by_id[case_id][0]
        return (command if command in KNOWN else "(unknown command)"), "error"
    if func == "test_informational_provenance":
        return READERS[case_id.split(":")[0]][0][0], "warning"
    if func == "test_file_size_limit":
        return case_id, "error"
    if func == "test_an_import_error_never_aborts":
        return "import", "error"
    return "collect", "signal"


#: cases of one test each: test name -> (command, promise)
UNPARAMETRIZED = {
    "test_a_killed_write_leaves_a_temporary_the_next_write_removes": ("collect", "signal"),
}

KNOWN = {
    "collect",
    "import",
    "corrupt",
    "estimate",
    "report",
    "servo",
    "servo-stats",
    "servo-plot",
    "sweep",
}


def main(page: Path) -> int:
    sys.path.insert(0, str(ROOT))
    from tests.cli.test_matrix import CASES

    argv_by_id = {c.id: c.argv for c in CASES}
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "junit.xml"
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "pytest",
                "-q",
                "tests/cli/test_matrix.py",
                "-m",
                "",  # the slow cases (processes of their own) too
                f"--junitxml={report}",
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
        )
        tree = ET.parse(report)
    cases: Counter[tuple[str, str]] = Counter()
    kept: Counter[tuple[str, str]] = Counter()
    for tc in tree.iter("testcase"):
        name = tc.get("name", "")
        if not name.startswith("test_") or ("[" not in name and name not in UNPARAMETRIZED):
            continue
        key = command_of(name, argv_by_id)
        cases[key] += 1
        if not any(child.tag in ("failure", "error", "skipped") for child in tc):
            kept[key] += 1
    rows = [
        "| command | bad inputs: one-line error, inputs unchanged, no file left | "
        "malformed provenance only recorded: warned, went on | signals mid-write |",
        "|---|---:|---:|---:|",
    ]

    def cell(cmd: str, kind: str) -> str:
        n = cases[(cmd, kind)]
        return f"{kept[(cmd, kind)]} of {n}" if n else "-"

    commands = sorted({cmd for cmd, _ in cases}, key=lambda c: (c.startswith("("), c))
    for cmd in commands:
        rows.append(
            f"| `{cmd}` | {cell(cmd, 'error')} | {cell(cmd, 'warning')} | {cell(cmd, 'signal')} |"
        )
    total, passed = sum(cases.values()), sum(kept.values())
    rows.append(f"| **all** | | | **{passed} of {total} cases** |")
    table = "\n".join(rows)
    text = page.read_text()
    before, _, rest = text.partition(START)
    _, _, after = rest.partition(END)
    page.write_text(f"{before}{START}\n{table}\n{END}{after}")
    print(table)
    return proc.returncode


if __name__ == "__main__":
    raise SystemExit(main(Path(sys.argv[1])))
