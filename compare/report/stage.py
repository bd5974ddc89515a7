"""The report stage: run directories → OUT/index.html (self-contained), summary.txt, the PNGs, report.json.

    from compare.report.stage import run_report
    run_report(["runs/sweep"], "runs/sweep/report")   # returns OUT/index.html

Each run directory is a case directory (holding case.toml) or a sweep directory of them;
every case's compare.json, fields, solutions (and fits, stability) are upstream artifacts,
checked to be what their names say before anything is drawn. report.json is the record
(provenance, cases, figures); the lifecycle (`granconv.stage`) hashes, skips, sets aside and
writes atomically. Content: compare.report.build; HTML: templates/report.html.
"""
from __future__ import annotations

import json
from pathlib import Path

from granconv.stage import Inputs, Stage, Writer

from compare.comparison.run_dir import case_dirs, require

REPORT_VERSION = 4
ROOT = Path(__file__).resolve().parents[2]
# the repository's docs/ in a checkout; in an installed wheel the copy packaged beside this module
DOCS = ROOT / "docs" if (ROOT / "docs" / "bench").is_dir() else Path(__file__).resolve().parent / "docs"


def default_out(run_dirs) -> Path:
    """RUN_DIR/report for one run directory, else report/ beside the first."""
    first = Path(run_dirs[0])
    return first / "report" if len(run_dirs) == 1 else first.parent / "report"


def _compare_models(p: Path) -> list[str]:
    try:
        models = json.loads(p.read_text()).get("models", [])
    except (OSError, ValueError, AttributeError):
        return []  # the reader (compare.report.inputs.Case) says what is wrong with it
    return [str(m) for m in models] if isinstance(models, list) else []


def case_upstream(i: int, d: Path) -> dict[str, Path]:
    """role → artifact of case directory `d` (number i in the report)."""
    up = {f"case.{i}": require(d, "case.toml"), f"fields.{i}": require(d, "fields.h5"),
          f"compare.{i}": require(d, "compare.json")}
    for m in _compare_models(up[f"compare.{i}"]):
        if (d / f"solution_{m}.h5").exists():
            up[f"solution_{m}.{i}"] = d / f"solution_{m}.h5"
        if (d / f"fit_{m}.json").exists():
            up[f"fit_{m}.{i}"] = d / f"fit_{m}.json"
    if (d / "stability_A.h5").exists():
        up[f"stability_A.{i}"] = d / "stability_A.h5"
    return up


def docs_upstream(docs: Path) -> dict[str, Path]:
    files = sorted((docs / "figures").glob("*.png")) + sorted((docs / "bench").glob("*.json"))
    return {f"doc.{p.parent.name}/{p.name}": p for p in files}


class ReportStage(Stage):
    """One HTML report over the cases of the given run directories."""

    name = "report"
    version = REPORT_VERSION

    def __init__(self, run_dirs, out=None, docs=None, *, log=None):
        super().__init__(log=log)
        self.run_dirs = [Path(d) for d in run_dirs]
        self.out = Path(out) if out else default_out(self.run_dirs)
        self.docs = Path(docs) if docs else DOCS

    def outputs(self) -> list[Path]:
        return [self.out / "report.json", self.out / "index.html", self.out / "summary.txt"]

    def declare(self) -> Inputs:
        self.dirs = case_dirs(self.run_dirs)
        upstream = {}
        for i, d in enumerate(self.dirs):
            upstream.update(case_upstream(i, d))
        upstream.update(docs_upstream(self.docs))
        return Inputs(upstream=upstream, settings={"cases": [d.name for d in self.dirs]},
                      expect={r: (("cg", "seeds"), None) for r in upstream if r.startswith("fields.")})

    def _prepare(self) -> None:
        from compare.report.inputs import Case

        self.cases = [Case(d) for d in self.dirs]  # every input checked before anything is drawn
        if not (self.docs / "bench").is_dir() and not (self.docs / "figures").is_dir():
            self.log(f"no {self.docs}/bench or {self.docs}/figures: the speed, accuracy and stability section "
                     "is left out (pass --docs DIR)")

    def _compute(self):
        from compare.report.build import report_content

        return report_content(self.cases, self.docs)

    def _write(self, content, out: Writer) -> None:
        page, summary, figs = content
        for k, png in figs.items():
            out.bytes(self.out / f"{k}.png", png)
        out.text(self.out / "summary.txt", summary)
        out.text(self.out / "index.html", page)
        out.json(self.out / "report.json", {"cases": [str(d) for d in self.dirs],
                                            "figures": [f"{k}.png" for k in figs]})

    def _conclude(self, content) -> None:
        print(f"granconv report: {(self.out / 'index.html').resolve()}")


def run_report(run_dirs, out=None, docs=None, *, force: bool = False) -> Path:
    """Write the report over `run_dirs` into `out`; returns OUT/index.html."""
    stage = ReportStage(run_dirs, out, docs)
    stage.run(force=force, progress=False)
    return stage.out / "index.html"
