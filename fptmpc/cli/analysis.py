"""The ``figures`` and ``summary`` commands, and the paper-output writer.

``add_figures_parser`` and ``add_summary_parser`` register the sub-commands on the
``fptmpc`` parser (fptmpc/cli/__init__.py); ``add_analysis_parsers`` registers both on
a parser of one's own.  Each parser gets ``func=handler`` where ``handler(args) -> int``
is the exit code.  Plotting modules (matplotlib) load only when a handler runs.

``fptmpc sensitivity`` prints global sensitivity indices of a metric to a sampled study's
fields (fptmpc.analysis.sensitivity); ``fptmpc robustness`` its per-group quantiles and
divergence rates, with figures under ``-o`` (fptmpc.analysis.robustness,
robustness_figures).

``fptmpc figures`` draws the paper's Figs. 2–25 for the paper study; for any other
study the study-level figure (every metric across the grid axes) unless
``--scenario NAME`` (repeatable) or ``--all`` asks for per-scenario figure sets.
A file of store level summary gets the gradient-norm and eigenvalue figures drawn from
its per-horizon summaries (titled as such); figures whose arrays the file's store level
does not keep at all (the metrics level) are left out with a note naming the level they
need.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from fptmpc.analysis.reader import Study, open_study

__all__ = ["add_figures_parser", "add_summary_parser", "add_analysis_parsers",
           "add_sensitivity_parser", "add_robustness_parser",
           "write_paper_outputs", "write_figures", "skipped_notes"]

#: the 8 paper scenarios (= fptmpc.analysis.figures.PAPER_SCENARIOS), here so that the
#: parser does not load matplotlib
_PAPER = ("fast-loose-sharp", "fast-loose-soft", "fast-strict-sharp", "fast-strict-soft",
          "slow-loose-sharp", "slow-loose-soft", "slow-strict-sharp", "slow-strict-soft")


def _check_paper(study: Study) -> None:
    missing = [n for n in _PAPER if n not in study]
    if missing:
        raise ValueError(
            f"{study.path}: not a complete paper study; missing scenario(s) "
            f"{', '.join(missing)} (run `fptmpc run studies/paper.toml`)")
    pending = [n for n in _PAPER if study.scenario(n).status == "pending"]
    if pending:
        raise ValueError(
            f"{study.path}: paper scenario(s) {', '.join(pending)} not finished yet "
            f"(status pending); resume the study with `fptmpc run` on the same file")


def skipped_notes(skipped: list[tuple[str, str, str]], path: str | Path) -> list[str]:
    """One line per figure kind left out: which scenarios and the level it needs."""
    by_kind: dict[str, tuple[list[str], str]] = {}
    for name, kind, why in skipped:
        by_kind.setdefault(kind, ([], why))[0].append(name)
    lines = []
    for kind, (names, why) in by_kind.items():
        need = "full" if "'full'" in why else "summary"
        lines.append(f"skipped the {kind} figure of {len(names)} scenario(s): it needs store "
                     f"level {need!r} and {path} was written at a coarser level; run the "
                     f"study into a new file with --store {need} -o NEW.h5 to draw it")
    return lines


def write_paper_outputs(h5_path: str | Path, out_dir: str | Path, *,
                        formats: tuple[str, ...] = ("png", "pdf"), dpi: int = 110,
                        skipped: list[tuple[str, str, str]] | None = None) -> list[Path]:
    """Write the paper's figure set (Figs. 2–25, ``figNN_<scenario>_<kind>.<fmt>``)
    and the study summary (summary.csv, summary.md, summary_metrics.<fmt>) into
    ``out_dir``; returns every written path.  Raises ValueError naming the paper
    scenarios the file lacks or has not finished, or (unless ``skipped`` collects them)
    the figures its store level cannot draw."""
    from fptmpc.analysis.figures import save_figure_set
    from fptmpc.analysis.tables import write_summary

    paths: list[Path] = []
    with open_study(h5_path) as study:
        _check_paper(study)
        for name in _PAPER:
            paths += save_figure_set(study.scenario(name), out_dir, formats=formats, dpi=dpi,
                                     paper=True, skipped=skipped)
        paths += write_summary(study, out_dir, formats=formats, dpi=dpi)
    return paths


def write_figures(h5_path: str | Path, out_dir: str | Path, *,
                  scenarios: Sequence[str] | None = None, all_scenarios: bool = False,
                  formats: tuple[str, ...] = ("png", "pdf"), dpi: int = 110,
                  skipped: list[tuple[str, str, str]] | None = None) -> list[Path]:
    """Figures of a study.  A study holding all 8 paper scenarios (and no selection)
    gets the paper's numbered set; ``scenarios`` names scenarios for per-scenario sets
    (``<name>_<kind>.<fmt>``), ``all_scenarios`` draws them for every finished
    scenario; otherwise the study-level figure ``summary_metrics.<fmt>`` (also for the
    paper study when its store level keeps none of its figures' arrays)."""
    from fptmpc.analysis.figures import save_figure_set

    paths: list[Path] = []
    with open_study(h5_path) as study:
        is_paper = all(n in study for n in _PAPER)
        if scenarios:
            missing = [n for n in scenarios if n not in study]
            if missing:
                raise ValueError(f"{h5_path}: no scenario named {', '.join(missing)}")
            chosen = [study.scenario(n) for n in scenarios]
        elif is_paper and not all_scenarios:
            _check_paper(study)
            chosen = [study.scenario(n) for n in _PAPER]
        elif all_scenarios:
            chosen = [s for s in study if s.status != "pending"]
            if not chosen:
                raise ValueError(f"{h5_path}: no finished scenario to plot (all pending)")
        else:
            return _summary_figure(study, out_dir, formats, dpi)
        for scn in chosen:
            paths += save_figure_set(scn, out_dir, formats=formats, dpi=dpi,
                                     paper=is_paper and scn.name in _PAPER, skipped=skipped)
        if not paths and not scenarios and not all_scenarios:
            # the paper study at a level without its arrays: its study-level figure
            paths = _summary_figure(study, out_dir, formats, dpi)
    return paths


def _summary_figure(study, out_dir: str | Path, formats: tuple[str, ...],
                    dpi: int) -> list[Path]:
    """``summary_metrics.<fmt>``: the metrics over the grid axes (plot_metric_grid)."""
    from fptmpc.analysis.tables import plot_metric_grid

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fig, _ = plot_metric_grid(study)
    paths = []
    for ext in formats:
        path = out / f"summary_metrics.{ext}"
        fig.savefig(path, dpi=dpi)
        paths.append(path)
    return paths


def _formats(text: str) -> tuple[str, ...]:
    fmts = tuple(f.strip().lower() for f in text.split(",") if f.strip())
    bad = [f for f in fmts if f not in ("png", "pdf", "svg")]
    if bad or not fmts:
        raise argparse.ArgumentTypeError(f"--formats: use png, pdf and/or svg, got {text!r}")
    return fmts


def _unreadable(path: str, exc: BaseException) -> str:
    text = str(exc).replace("\n", " ")[:160]
    return (f"{path}: the HDF5 library cannot read part of it ({type(exc).__name__}: {text}); "
            f"the file is damaged: `fptmpc check {path}` says where")


def _figures_handler(args: argparse.Namespace) -> int:
    skipped: list[tuple[str, str, str]] = []
    try:
        paths = write_figures(args.file, args.output, scenarios=args.scenario,
                              all_scenarios=args.all, formats=args.formats, dpi=args.dpi,
                              skipped=skipped)
    except (ValueError, KeyError) as exc:
        print(f"fptmpc figures: error: {str(exc).strip(chr(34))}", file=sys.stderr)
        return 2
    except (OSError, RuntimeError) as exc:  # the HDF5 library on a damaged file
        print(f"fptmpc figures: error: {_unreadable(args.file, exc)}", file=sys.stderr)
        return 2
    for line in skipped_notes(skipped, args.file):
        print(f"fptmpc figures: {line}", file=sys.stderr)
    if not paths:
        print(f"fptmpc figures: error: nothing to draw from {args.file} at its store level; "
              f"`fptmpc summary {args.file}` shows its table", file=sys.stderr)
        return 2
    print(f"wrote {len(paths)} figure files to {Path(args.output).resolve()}")
    if not args.scenario and not args.all and not skipped and all(
            p.stem == "summary_metrics" for p in paths):
        print("per-scenario figure sets: add --scenario NAME (repeatable) or --all")
    return 0


def _summary_handler(args: argparse.Namespace) -> int:
    from fptmpc.analysis.tables import summary_markdown, write_summary

    try:
        with open_study(args.file) as study:
            if args.output is None:
                print(summary_markdown(study), end="")
                return 0
            paths = write_summary(study, args.output, formats=args.formats, dpi=args.dpi)
    except (ValueError, KeyError) as exc:
        print(f"fptmpc summary: error: {exc}", file=sys.stderr)
        return 2
    except (OSError, RuntimeError) as exc:  # the HDF5 library on a damaged file
        print(f"fptmpc summary: error: {_unreadable(args.file, exc)}", file=sys.stderr)
        return 2
    for p in paths:
        print(p)
    return 0


def add_figures_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``figures FILE.h5 -o DIR`` on an argparse ``add_subparsers()`` object."""
    fig = subparsers.add_parser(
        "figures", help="draw figures from a study file",
        description="Draw figures from a study file: the paper's Figs. 2-25 for the paper "
                    "study; for other studies the study-level figure (every metric across "
                    "the grid axes), and per-scenario sets (trajectories, gradient norm, "
                    "JtJ eigenvalues) with --scenario NAME or --all.")
    fig.add_argument("file", metavar="FILE.h5", help="study file written by `fptmpc run`")
    fig.add_argument("-o", "--output", required=True, metavar="DIR", help="output directory")
    fig.add_argument("--scenario", action="append", metavar="NAME",
                     help="a figure set for this scenario (repeatable)")
    fig.add_argument("--all", action="store_true",
                     help="a figure set for every finished scenario (3 figures each)")
    fig.add_argument("--formats", type=_formats, default=("png", "pdf"),
                     help="comma-separated: png,pdf,svg (default png,pdf)")
    fig.add_argument("--dpi", type=int, default=110, help="PNG resolution (default 110)")
    fig.set_defaults(func=_figures_handler)
    return fig


def add_summary_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``summary FILE.h5 [-o DIR]`` on an argparse ``add_subparsers()`` object."""
    summ = subparsers.add_parser(
        "summary", help="summarize a study file (table + metric plots)",
        description="Table of every scenario's parameters and metrics. Without -o the "
                    "Markdown table goes to stdout; with -o DIR summary.csv, summary.md and "
                    "summary_metrics.png/pdf are written.")
    summ.add_argument("file", metavar="FILE.h5", help="study file written by `fptmpc run`")
    summ.add_argument("-o", "--output", metavar="DIR", default=None, help="output directory")
    summ.add_argument("--formats", type=_formats, default=("png", "pdf"),
                      help="comma-separated: png,pdf,svg (default png,pdf)")
    summ.add_argument("--dpi", type=int, default=110, help="PNG resolution (default 110)")
    summ.set_defaults(func=_summary_handler)
    return summ


def add_analysis_parsers(subparsers: argparse._SubParsersAction) -> None:
    """Register both ``figures`` and ``summary`` (as ``fptmpc`` does)."""
    add_figures_parser(subparsers)
    add_summary_parser(subparsers)


# ------------------------------------------------------------ sensitivity, robustness


def _table_text(df, first: list[str]) -> str:
    """A plain aligned text table of a DataFrame (floats to 4 significant digits)."""
    import math

    cols = first + [c for c in df.columns if c not in first]
    cells = [[str(c) for c in cols]]
    for rec in df.to_dict("records"):
        row = []
        for c in cols:
            v = rec.get(c)
            row.append("–" if isinstance(v, float) and math.isnan(v) else
                       f"{v:.4g}" if isinstance(v, float) else str(v))
        cells.append(row)
    widths = [max(len(r[j]) for r in cells) for j in range(len(cols))]
    return "\n".join("  ".join(v.ljust(w) if j == 0 else v.rjust(w)
                               for j, (v, w) in enumerate(zip(r, widths, strict=True)))
                     for r in cells) + "\n"


def _sensitivity_handler(args: argparse.Namespace) -> int:
    from fptmpc.analysis.sensitivity import SALibMissing, sensitivity

    try:
        with open_study(args.file) as study:
            df = sensitivity(study, args.metric, args.method)
    except SALibMissing as exc:
        print(f"fptmpc sensitivity: error: {exc}", file=sys.stderr)
        return 2
    except (ValueError, KeyError) as exc:
        print(f"fptmpc sensitivity: error: {str(exc).strip(chr(34))}", file=sys.stderr)
        return 2
    except (OSError, RuntimeError) as exc:
        print(f"fptmpc sensitivity: error: {_unreadable(args.file, exc)}", file=sys.stderr)
        return 2
    if args.json:
        import json

        print(json.dumps({"metric": args.metric, "method": df.attrs["method"],
                          "design": df.attrs["design"], "rows": df.to_dict("records")}))
        return 0
    print(f"# sensitivity of {args.metric} to the sampled fields: method "
          f"{df.attrs['method']}, [sample] method {df.attrs['design']}, n {df.attrs['n']}; "
          f"rows = scenarios with status ok used")
    print(_table_text(df, ["field"]), end="")
    return 0


def add_sensitivity_parser(subparsers: argparse._SubParsersAction
                           ) -> argparse.ArgumentParser:
    """Register ``sensitivity FILE.h5 --metric NAME`` on an ``add_subparsers()`` object."""
    from fptmpc.analysis.sensitivity import METHODS

    p = subparsers.add_parser(
        "sensitivity", help="global sensitivity indices of a metric to the sampled fields",
        description="One row per sampled field of the study's [sample] table (per group "
                    "of grid values) with its indices: Spearman rank correlation always; "
                    "rbd-fast, delta, pawn (any design) or sobol (a saltelli design) "
                    "through SALib (pip install 'fptmpc[sensitivity]'). Default: sobol for "
                    "a saltelli design, else rbd-fast.")
    p.add_argument("file", metavar="FILE.h5", help="study file written by `fptmpc run`")
    p.add_argument("--metric", required=True, metavar="NAME",
                   help="a metric of the study, e.g. rms_realized_nominal")
    p.add_argument("--method", choices=METHODS, default=None,
                   help="indices to compute (default: sobol for a saltelli design, "
                        "else rbd-fast)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_sensitivity_handler)
    return p


def _robustness_handler(args: argparse.Namespace) -> int:
    from fptmpc.analysis.robustness import robustness_markdown, robustness_table

    try:
        with open_study(args.file) as study:
            if args.output is not None:
                from fptmpc.analysis.robustness_figures import write_robustness

                paths = write_robustness(study, args.output, by=args.by,
                                         metrics=args.metric, formats=args.formats,
                                         dpi=args.dpi)
                for path in paths:
                    print(path)
                return 0
            df = robustness_table(study, args.by, args.metric)
    except (ValueError, KeyError) as exc:
        print(f"fptmpc robustness: error: {str(exc).strip(chr(34))}", file=sys.stderr)
        return 2
    except (OSError, RuntimeError) as exc:
        print(f"fptmpc robustness: error: {_unreadable(args.file, exc)}", file=sys.stderr)
        return 2
    print(robustness_markdown(df), end="")
    return 0


def add_robustness_parser(subparsers: argparse._SubParsersAction
                          ) -> argparse.ArgumentParser:
    """Register ``robustness FILE.h5 [--by AXIS] [-o DIR]`` on an ``add_subparsers()``
    object."""
    p = subparsers.add_parser(
        "robustness", help="metric quantiles and divergence rates per group of an axis",
        description="Per value of --by (default: the whole study): scenario counts, the "
                    "fractions diverged and failed with Wilson 95 %% intervals, and the "
                    "5/25/50/75/95 %% quantiles of each metric over the ok scenarios. "
                    "Without -o a Markdown table goes to stdout; with -o DIR "
                    "robustness.csv, robustness.md, ECDF and metric-vs-sampled-field "
                    "figures are written.")
    p.add_argument("file", metavar="FILE.h5", help="study file written by `fptmpc run`")
    p.add_argument("--by", metavar="AXIS", default=None,
                   help="group by this parameter (a grid axis, e.g. controller.A)")
    p.add_argument("--metric", action="append", metavar="NAME",
                   help="a metric to report (repeatable; default: every tracking and "
                        "force metric)")
    p.add_argument("-o", "--output", metavar="DIR", default=None, help="output directory")
    p.add_argument("--formats", type=_formats, default=("png",),
                   help="comma-separated: png,pdf,svg (default png)")
    p.add_argument("--dpi", type=int, default=110, help="PNG resolution (default 110)")
    p.set_defaults(func=_robustness_handler)
    return p
