"""Run every benchmarks/bench_*.py and record the results (``make bench``).

Each benchmark runs in its own Python process (``bench_<name>.py --json``),
its table is printed, and its section of ``docs/benchmarks.md`` (between the
markers ``<!-- bench:<name> -->`` and ``<!-- /bench:<name> -->``) is replaced,
or appended when new, with the date and the machine it was measured on.
Everything else in that file is kept as written.

    python benchmarks/run_all.py [--only NAME ...] [--no-write]

Exits non-zero when a benchmark fails to run; a missed goal is reported in its
table (and with ``ok: false``) but does not fail the run.
"""

from __future__ import annotations

import argparse
import datetime
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from common import ROOT, machine, table  # noqa: E402

DOC = ROOT / "docs" / "benchmarks.md"
HEADER = """# Benchmarks

Measured figures of HOI Animator against the goals of its issues. `make bench`
(`benchmarks/run_all.py`) runs every `benchmarks/bench_*.py` and rewrites its
section below with the date and the machine.
"""


def discover(only=None) -> list[Path]:
    scripts = sorted(HERE.glob("bench_*.py"))
    if only:
        scripts = [s for s in scripts if s.stem.removeprefix("bench_") in only]
    return scripts


def run_one(script: Path) -> dict:
    with tempfile.TemporaryDirectory(prefix="hoi-bench-") as tmp:
        out = Path(tmp) / "result.json"
        proc = subprocess.run([sys.executable, str(script), "--json", str(out)], cwd=ROOT,
                              capture_output=True, text=True)
        if proc.returncode != 0 or not out.is_file():
            raise RuntimeError(f"{script.name} failed ({proc.returncode}):\n"
                               f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
        result = json.loads(out.read_text())
    result.setdefault("name", script.stem.removeprefix("bench_"))
    return result


def section(result: dict, date: str, where: str) -> str:
    name = result["name"]
    status = "" if result.get("ok", True) else " **A goal is missed.**"
    parts = [f"<!-- bench:{name} -->", f"## {result['title']}", "",
             f"`benchmarks/bench_{name}.py`, measured {date} on {where}.{status}", "",
             table(result["rows"])]
    for note in result.get("notes", []):
        parts += ["", note]
    parts.append(f"<!-- /bench:{name} -->")
    return "\n".join(parts)


def update_doc(text: str, name: str, new_section: str) -> str:
    pattern = re.compile(rf"<!-- bench:{re.escape(name)} -->.*?<!-- /bench:{re.escape(name)} -->",
                         re.S)
    if pattern.search(text):
        return pattern.sub(lambda _: new_section, text, count=1)
    return text.rstrip("\n") + "\n\n" + new_section + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="run the benchmarks")
    parser.add_argument("--only", nargs="*", help="benchmark names (bench_<name>.py)")
    parser.add_argument("--no-write", action="store_true", help="do not touch docs/benchmarks.md")
    args = parser.parse_args(argv)
    scripts = discover(args.only)
    if not scripts:
        print("run_all: no benchmarks found", file=sys.stderr)
        return 1
    date = datetime.date.today().isoformat()
    where = machine()
    print(f"Benchmarks, {date}, {where}\n")
    failed = []
    blocks = {}
    for script in scripts:
        print(f"running {script.name} ...", flush=True)
        try:
            result = run_one(script)
        except Exception as exc:  # keep going: report every benchmark
            print(f"  FAILED: {exc}\n", flush=True)
            failed.append(script.name)
            continue
        block = section(result, date, where)
        print(block.split("\n", 1)[1].rsplit("\n", 1)[0] + "\n", flush=True)
        blocks[result["name"]] = block
    if not args.no_write:
        # read the document only now: another run that finished meanwhile keeps its sections
        text = DOC.read_text() if DOC.is_file() else HEADER
        for name, block in blocks.items():
            text = update_doc(text, name, block)
        DOC.parent.mkdir(exist_ok=True)
        DOC.write_text(text if text.endswith("\n") else text + "\n")
        print(f"results recorded in {DOC.relative_to(ROOT)}")
    if failed:
        print(f"run_all: failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
