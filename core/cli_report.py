"""``hoi report RUN... -o OUT.md|OUT.html|DIR``: a page of a run's numbers and pictures (core/report.py).

With a file name ending in .md or .html, one page with a section per run; with an existing folder,
one page per run, ``DIR/<run file stem>.md`` (``--format html``: ``.html``).
"""

from __future__ import annotations

from pathlib import Path

from .errors import InvalidInputError


def cmd_report(args) -> int:
    from .report import run_kind, write_report

    out = Path(args.output)
    options = {"truth": args.truth, "plots": args.plots or (), "verify": args.verify}
    if out.is_dir():
        runs = [Path(r) for r in args.runs]
        for run in runs:
            run_kind(run)  # every run known before a page is written
        stems = [r.stem for r in runs]
        twins = sorted({s for s in stems if stems.count(s) > 1})
        if twins:
            raise InvalidInputError(f"-o {out}: several runs named {', '.join(twins)} would write the same page; "
                                    "give them one by one with -o PAGE.md")
        suffix = ".html" if args.format == "html" else ".md"
        written = [write_report([r], out / f"{r.stem}{suffix}", **options) for r in runs]
    else:
        if args.format is not None:
            raise InvalidInputError("--format is for -o DIR; a page's name says its format (OUT.md or OUT.html)")
        written = [write_report(args.runs, out, **options)]
    for result in written:
        print(f"{result['page']}: {', '.join(result['kinds'])}, {len(result['pictures'])} pictures")
    return 0


def add_commands(sub) -> None:
    """Add ``hoi report`` to the ``hoi`` parser's subparsers."""
    p = sub.add_parser("report", help="a Markdown or HTML page of runs: recordings, trainings, priors, shots",
                       description="Write a page with the numbers and pictures of runs: a recording (.mcap: what "
                                   "hoi info says; a tracking result's error against ground truth with its curve), "
                                   "a training (.hoimodel: states, transitions, offsets, the training's plots), a "
                                   "prior (.npz: sequences, samples, kernel widths, a density picture) or a shot "
                                   "(<scene>_metrics.json of hoi animate --metrics, or hoi batch's manifest "
                                   "hoi_batch/<scene>.json). Pictures outside the page's folder are copied into "
                                   "<page>_pictures/ beside it.")
    p.add_argument("runs", nargs="+", metavar="RUN")
    p.add_argument("-o", "--output", required=True, metavar="OUT.md|OUT.html|DIR",
                   help="the page (its name ends in .md or .html); an existing folder: one page per run")
    p.add_argument("--format", choices=("md", "html"), help="with -o DIR: the pages' format (default md)")
    p.add_argument("--truth", metavar="GT.mcap", help="ground truth for the tracking results among the runs "
                                                      "(default: the recording a track was made from, when it has "
                                                      "ground truth)")
    p.add_argument("--plots", action="append", metavar="DIR", help="a folder where 'hoi train --plots' wrote a "
                                                                   "training's pictures (default: beside the model "
                                                                   "and its plots/ folder); may be repeated")
    p.add_argument("--verify", action="store_true", help="decode every frame of the recordings (as hoi info does)")
    p.set_defaults(func=cmd_report)
