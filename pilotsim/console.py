"""The terminal side of the CLI: rich tables that never cut a number or a name, the progress bar,
and the printed form of each command's result. Renders what the library returns; computes nothing."""

from __future__ import annotations

from typing import TYPE_CHECKING

import click

if TYPE_CHECKING:
    from pilotsim.study import StudySummary
    from pilotsim.design import DesignPrediction, MonteCarloComparison, OptimizeResult
    from pilotsim.diagnose import Diagnosis
    from pilotsim.track import TrackResult
    from pilotsim.sweep import SweepResults, SweepSummary


def column(table, header: str, justify: str = "right", wrap: bool = False) -> None:
    """A table column that never cuts a number or a name with an ellipsis: its cells stay on one line
    (``wrap``: prose, which may wrap at spaces), and anything still too long folds onto the next line.
    Headers of narrow columns break at an explicit newline."""
    table.add_column(header, justify=justify, no_wrap=not wrap, overflow="fold")


def print_table(console, table) -> None:
    """Print ``table`` with every one-line cell whole. rich narrows the prose columns first, but past
    that it would crop one-line cells (``no_wrap``) silently: where the console is narrower than the
    table's narrowest whole layout, print at that width instead (a terminal then wraps the lines)."""
    from rich.cells import cell_len
    from rich.console import Console

    def least(column) -> int:
        texts = [str(t) for t in (column.header, *column.cells)]
        pieces = [ln for t in texts for ln in t.splitlines()] if column.no_wrap else [w for t in texts for w in t.split()]
        return max(map(cell_len, pieces), default=1)

    need = sum(least(c) for c in table.columns) + 3 * len(table.columns) + 1  # padding and rules
    if need > console.width:
        console = Console(width=need)
    console.print(table)


class ProgressBar:
    """A rich progress bar with rate and time left, fed (done, total) by the library."""

    def __init__(self, what: str) -> None:
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        self.progress = Progress(TextColumn(what), BarColumn(), MofNCompleteColumn(),
                                 TextColumn("{task.fields[rate]}"), TimeRemainingColumn(), transient=False,
                                 console=Console(stderr=True))  # stdout holds only the results
        self.task = None
        self.start = None

    def __enter__(self):
        import time

        def update(done: int, total: int) -> None:
            now = time.perf_counter()
            if self.task is None:  # started on the first report, so early errors print alone
                self.progress.start()
                self.task = self.progress.add_task("", total=total, completed=done, rate="")
                self.start, self.first = now, done
                return
            rate = (done - self.first) / max(now - self.start, 1e-9)
            self.progress.update(self.task, completed=done, total=total, rate=f"{rate:.1f}/s")

        return update

    def __exit__(self, *exc) -> None:
        if self.task is not None:  # never started: stopping would print an empty line
            self.progress.stop()


def print_fit(row: dict) -> None:
    """One file's fit (the dict of :meth:`pilotsim.records.FileFit.row`): the estimates with their
    standard errors, then one line of VAF, cost, BIC, samples, evaluations, time and convergence (and
    the validation's VAF, where there is one)."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{row['file']}: {row['model']} ({row['estimator']})", title_justify="left")
    for col in ("parameter", "estimate", "std error\n(CRB)", "std error\n(robust)"):
        column(table, col, "right" if col != "parameter" else "left")
    for name, value in row["estimates"].items():
        table.add_row(name, f"{value:.4g}", f"{row['std_errors'][name]:.2g}",
                      f"{row['std_errors_robust'].get(name, float('nan')):.2g}")
    console = Console()
    print_table(console, table)
    line = (f"VAF {row['vaf']:.2f} %, cost {row['cost']:.4g}, BIC {row['bic']:.1f}, {row['n_samples']} samples "
            f"at {row['fs']:g} Hz ({row['initial']} initial conditions), {row['n_evaluations']} evaluations, "
            f"{row['seconds']:.2f} s, {'converged' if row['converged'] else 'NOT converged'}")
    if "validation" in row:
        line += f"; validation VAF {row['validation']['vaf']:.2f} % on {row['validation']['file']}"
    console.print(line)


def print_summary(study: SweepResults) -> None:
    """A swept study (:class:`pilotsim.sweep.SweepResults`): the summary per condition and parameter (the
    statistics columns of :func:`pilotsim.stats.table_columns`, to fit 80 characters), then each
    condition's definition."""
    from rich.console import Console
    from rich.table import Table

    from pilotsim.report import describe_forcing, describe_overrides
    from pilotsim.stats import table_columns

    columns = table_columns(statistics_only=True)
    table = Table(title="estimates per condition (bias and std in % of the true value)", title_justify="left",
                  show_edge=False, pad_edge=False)  # nine columns in 80 characters
    for col in ("condition", "parameter"):
        column(table, col, "left")
    for c in columns:
        column(table, c.label.replace(" ", "\n"))
    for cond, params in study.summary.conditions.items():
        for k, s in params.items():
            table.add_row(cond, k, *(s.text(c.field) for c in columns))
        table.add_section()
    print_table(Console(), table)
    for name, d in study.definitions.items():
        over = describe_overrides(d.run)
        click.echo(f"{name}: target {describe_forcing(d.target)}, disturbance "
                   f"{describe_forcing(d.disturbance)}" + (f", run {over}" if over else ""))


def print_sweep(summary: SweepSummary) -> None:
    """What a sweep did (:class:`pilotsim.sweep.SweepSummary`), in one line."""
    click.echo(f"{summary.store}: {summary.total} identifications ({summary.already_done} already there, "
               f"{summary.ran} run now)")


def print_diagnosis(d: Diagnosis) -> None:
    """A diagnosis (:class:`pilotsim.diagnose.Diagnosis`): what the experiment rules out, a table of
    the candidates of each step, what was named and the validation."""
    from rich.console import Console
    from rich.table import Table

    console = Console()
    for e in d.excluded:
        console.print(f"not a candidate: {e.effect} ({e.reason})")
    if not d.experiment_known:
        console.print("the experiment (display, motion) is not known: every effect is a candidate")
    for st in d.steps:
        title = f"{st.model}: VAF {st.vaf:.2f} %, cost {st.cost:.4g}, BIC {st.bic:.1f}"
        if not st.candidates:
            console.print(title)
            continue
        fp = st.family_p
        if fp is not None:
            title += (f"; family-wise p {fp:.3g} " + ("< alpha: something is missing" if fp < d.alpha
                                                     else ">= alpha: nothing significant"))
        table = Table(title=title, title_justify="left", show_edge=False, pad_edge=False)  # fits 80 characters
        for col in ("candidate", "statistic", "probes", "p", "p\ncorrected", "VAF\nrefitted", "LR p"):
            column(table, col, "left" if col == "candidate" else "right")
        for c in sorted(st.candidates, key=lambda c: c.p_adjusted):
            table.add_row(c.effect, f"{c.statistic:.2f}", str(c.probes), f"{c.p_value:.3g}",
                          f"{c.p_adjusted:.3g}", f"{c.vaf:.2f}" if c.vaf is not None else "-",
                          f"{c.lr_p:.3g}" if c.lr_p is not None else "-")
        print_table(console, table)
    named = ", ".join(d.named_effects) if d.named_effects else "nothing (no candidate is significant)"
    console.print(f"named: {named}; final model {d.final_model}")
    for v in d.validation or []:
        console.print(f"validation on {v.file}: {v.model} VAF {v.vaf:.2f} %")


def print_frf(r) -> None:
    """An FrfResult: the estimates' table, the margins of the open loop, and the result's notes."""
    import numpy as np
    from rich.console import Console
    from rich.table import Table

    console = Console()
    for note in r.notes:
        console.print(f"note: {note}")
    if not r.channels:
        console.print(f"{r.file}: {r.statement}")
        return
    table = Table(title=f"{r.file}: {r.model}, {r.segments} segment(s)", title_justify="left",
                  show_edge=False, pad_edge=False)  # two channels (ten columns) in 80 characters
    column(table, "omega\nrad/s")
    column(table, "by", "left")  # ft or fd: the forcing function this frequency belongs to
    for n in r.channels:
        for col in (f"|{n}|", "phase\ndeg", "std", "SNR\ndB"):
            column(table, col)
    first = next(iter(r.channels.values()))
    for i, w in enumerate(first.omega):
        cells = []
        for c in r.channels.values():
            h = c.response[i]
            mark = "*" if c.extrapolated and c.extrapolated[i] else ""
            cells += [f"{abs(h):.4g}{mark}", f"{np.degrees(np.angle(h)):.1f}", f"{c.std[i]:.2g}", f"{c.snr_db[i]:.1f}"]
        table.add_row(f"{w:.3f}", first.forcing[i], *cells)
    print_table(console, table)
    if any(any(c.extrapolated) for c in r.channels.values()):
        console.print("*: extrapolated (the line lies outside the other forcing function's lines, from which "
                      "this estimate is interpolated)")

    def number(v, spec):
        return "-" if v is None else format(v, spec)

    for key, m in (("estimate", r.margins.estimate), ("model", r.margins.model)):
        if m is None:
            continue
        if m.unavailable:
            console.print(f"{key}: margins unavailable ({m.unavailable})")
            continue
        console.print(f"{key}: crossover {number(m.crossover_frequency, '.3g')} rad/s, phase margin "
                      f"{number(m.phase_margin, '.1f')} deg, gain margin {number(m.gain_margin, '.3g')}")


def print_design(result: DesignPrediction | MonteCarloComparison, as_json: bool = False) -> None:
    """A design prediction (or one beside a store's Monte Carlo): its table, or one JSON object."""
    import json

    from pilotsim.report.design import design_json, design_text

    click.echo(json.dumps(design_json(result)) if as_json else design_text(result))


def print_optimize(result: OptimizeResult, as_json: bool = False, output: str | None = None) -> None:
    """A design search's outcome (and the file it wrote); with JSON, its warning also goes to stderr."""
    import json

    from pilotsim.report.design import optimize_json, optimize_text

    if as_json:
        click.echo(json.dumps(optimize_json(result)))
        if result.warning:
            click.echo(f"warning: {result.warning}", err=True)
    else:
        click.echo(optimize_text(result) + (f"\nwrote {output}" if output is not None else ""))


def print_study(summary: "StudySummary") -> None:
    """A study's summary: who and what, the files it could not use, each measure per condition with
    the condition effect's test."""
    from rich.console import Console
    from rich.table import Table

    term = Console()
    term.print(f"{len(summary.subjects)} subjects, {summary.trials} trials; conditions "
               f"{', '.join(summary.conditions)} ({summary.within or 'no within factor'})")
    for title, items in (("failed", summary.failed), ("flagged", summary.flagged)):
        for i in items:
            term.print(f"{title}: {i.file}{'' if i.index is None else f' [{i.index}]'}: {i.error}")
    if summary.skipped:
        term.print(f"skipped: {len(summary.skipped)} file(s) (not trials, or left out; the report lists them)")
    for w in summary.warnings:
        term.print(f"warning: {w}")
    table = Table(title="measures per condition: mean [95 % CI] across subjects; the condition effect",
                  title_justify="left", show_edge=False, pad_edge=False)
    for col in ("measure", "condition", "mean", "95 % CI", "n", "test", "p"):
        column(table, col, "left" if col in ("measure", "condition", "test") else "right")

    def f(v, spec=".4g"):
        return "-" if v is None else format(v, spec)

    for name, comp in summary.measures.items():
        for k, (level, s) in enumerate(comp.levels.items()):
            test = comp.test if k == 0 else None
            table.add_row(name if k == 0 else "", level, f(s.mean), f"[{f(s.ci[0], '.3g')}, {f(s.ci[1], '.3g')}]",
                          str(s.n), (test.method if test else (comp.reason or "-")) if k == 0 else "",
                          f(test.p, ".3g") if test else "")
        table.add_section()
    print_table(term, table)


def print_track(result: "TrackResult") -> None:
    """A tracked run (:class:`pilotsim.track.TrackResult`): per parameter the time-invariant fit, the
    smoothed estimate at the start and the end, its range, the random walk and the band factor."""
    from rich.console import Console
    from rich.table import Table

    from pilotsim.report.track import HEADER, summary_rows

    table = Table(title=f"{result.file}: {result.model} tracked over {len(result.t)} blocks of {result.block:g} s",
                  title_justify="left")
    for col in HEADER:
        column(table, col, "left" if col == "parameter" else "right")
    for row in summary_rows(result):
        table.add_row(*row)
    console = Console()
    print_table(console, table)
    line = (f"log-likelihood {result.loglik:.1f} (constant parameters: {result.loglik_constant:.1f}), whitening AR "
            f"order {result.noise_order}, {result.evaluations} filter passes, {result.seconds:.2f} s")
    for jump in result.jumps:
        moved = ", ".join(f"{name} {c.before:.3g} -> {c.after:.3g}" for name, c in jump.changes.items())
        line += f"; a sudden change at {jump.t:.1f} s: {moved} (LR {jump.single:.0f} > {result.jump_threshold:.1f})"
    if result.baseline is not None:
        line += f"; recursive-ARX baseline memory {result.baseline.memory:g} s"
    console.print(line)
