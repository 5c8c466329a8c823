"""The ``pilotsim`` command line: each command parses its options, calls one library function and
turns library errors into one-line messages (exit 1) or usage errors (exit 2)."""

from __future__ import annotations

import functools
import json
import sys
from pathlib import Path
from typing import Any, Callable

import click
from pydantic import ValidationError

from pilotsim.version import __version__
from pilotsim import console, defaults
from pilotsim.errors import PilotsimError, describe_validation_error


def _errors(fn):
    """Library errors become one-line messages, never tracebacks."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except PilotsimError as exc:
            raise click.ClickException(str(exc)) from None
        except ValidationError as exc:
            raise click.ClickException(describe_validation_error(exc)) from None

    return wrapper


def _show(as_json: Any, print_table: Callable[[], None], out_dir: str | None,
          write_report: Callable[[str], Any]) -> None:
    """A result on the terminal (``as_json``: the JSON to print instead of the table) and, where
    ``out_dir`` is given, its report folder written and named."""
    if as_json is not None:
        click.echo(json.dumps(as_json))
    else:
        print_table()
    if out_dir:
        path = write_report(out_dir)
        if as_json is None:
            click.echo(f"wrote {path}")


def parse_value(text: str) -> Any:
    """A KEY=VALUE value: JSON where it parses (3, 0.5, [1,2], true), a comma list of those, else text."""
    try:
        return json.loads(text)
    except ValueError:
        pass
    if "," in text:
        return [parse_value(p.strip()) for p in text.split(",")]
    return text


def parse_pairs(pairs: tuple[str, ...], option: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise click.UsageError(f"{option} expects KEY=VALUE, got {pair!r}")
        out[key.strip()] = parse_value(value.strip())
    return out


def load_toml(path: str | None) -> dict[str, Any]:
    from pilotsim.io import load_toml as load

    return load(path)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="pilotsim")
def cli() -> None:
    """Forcing functions, closed-loop simulation and identification of pilot models."""


@cli.command()
@click.option("--target", "target", metavar="NAME", help="Target forcing function (default: multisine).")
@click.option("--target-param", multiple=True, metavar="KEY=VALUE", help="Target parameter; repeatable.")
@click.option("--disturbance", metavar="NAME", help="Disturbance forcing function (default: multisine, Table 2).")
@click.option("--disturbance-param", multiple=True, metavar="KEY=VALUE", help="Disturbance parameter; repeatable.")
@click.option("--model", metavar="NAME", help="Pilot model preset (default: pool2011).")
@click.option("--param", multiple=True, metavar="KEY=VALUE", help="Pilot parameter, e.g. K_pv=1.3; repeatable.")
@click.option("--effect", "effect", multiple=True, metavar="NAME", help="Effect to add to the model; repeatable.")
@click.option("--effect-param", multiple=True, metavar="KEY=VALUE", help="Effect parameter, e.g. K_ff=0.8.")
@click.option("--controlled-element", metavar="EXPR", help="H_c(s), e.g. '4/s^2' (default) or '1/s'.")
@click.option("--stick-gain", type=float, help="K_du (default 0.2865).")
@click.option("--remnant-ratio", type=float, help="var(n)/var(u) over the window (default 0.2; 0: none).")
@click.option("--seed", type=int, help="Seed of the remnant noise (default 0).")
@click.option("--duration", type=float, help="Run length, s (default 90).")
@click.option("--measurement-window", type=float, help="Final part used for identification, s (default 81.92).")
@click.option("--fs", type=float, help="Sample rate, Hz (default 100).")
@click.option("--display", type=click.Choice(["compensatory", "pursuit", "preview"]),
              help="The experiment's display, written to the metadata (default: from the model).")
@click.option("--motion/--no-motion", default=None, help="Whether the simulator moved (default: from the model).")
@click.option("--config", "config_file", type=click.Path(dir_okay=False), help="TOML file with these settings.")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="Output .csv or .npz.")
@_errors
def simulate(target, target_param, disturbance, disturbance_param, model, param, effect, effect_param,
             controlled_element, stick_gain, remnant_ratio, seed, duration, measurement_window, fs, display, motion,
             config_file, output) -> None:
    """Simulate the closed loop and write the run in the exchange format."""
    from pilotsim.io import check_writable, write_record
    from pilotsim.records import RunConfig
    from pilotsim.simulate import simulate as run

    check_writable(output)
    if effect_param and not (effect or load_toml(config_file).get("effects")):
        raise click.UsageError("--effect-param needs an --effect")
    config = RunConfig.merged(
        load_toml(config_file), target=target, target_params=parse_pairs(target_param, "--target-param"),
        disturbance=disturbance, disturbance_params=parse_pairs(disturbance_param, "--disturbance-param"),
        params={**parse_pairs(param, "--param"), **parse_pairs(effect_param, "--effect-param")},
        effects=list(effect), model=model, controlled_element=controlled_element, stick_gain=stick_gain,
        remnant_ratio=remnant_ratio, seed=seed, duration=duration, measurement_window=measurement_window, fs=fs,
        display=display, motion=motion)
    record = run(config)
    path = write_record(record, output)
    m = record.metadata
    changing = [k for k in m.get("schedule", {})] + (["controlled element"] if "switch" in m else [])
    click.echo(f"wrote {path}: {record.n} samples at {record.fs:g} Hz, target {m['target']['name']}, "
               f"model {m['model']}, remnant K_n = {m['remnant_gain']:.4g} (var(n)/var(u) = {m['remnant_ratio']:g})"
               + (f"; scheduled: {', '.join(changing)}" if changing else ""))


@cli.command()
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
@_errors
def plugins(as_json: bool) -> None:
    """List the installed plugins, their parameters and distributions; exit 1 if any has a problem."""
    from pilotsim.plugins import parameter_rows, plugin_listing

    from pilotsim.hookspecs import GROUPS

    listing = plugin_listing(GROUPS)
    if as_json:
        click.echo(json.dumps(listing, indent=2))
    else:
        from rich.console import Console
        from rich.table import Table

        term = Console()
        for group, rows in listing["plugins"].items():
            term.print(f"[bold]{group}[/bold]")
            for row in rows:  # a table per plugin: four columns fit 80 characters without cutting a name
                table = Table(title=f"{row['name']} (from {row['distribution']} {row['version']})",
                              title_justify="left")
                for col in ("parameter", "default", "range", "description"):
                    console.column(table, col, "left", wrap=col in ("range", "description"))
                for cells in parameter_rows(row["parameters"]):
                    table.add_row(*cells)
                console.print_table(term, table)
        for p in listing["problems"]:
            click.echo(f"problem: {p['group']} plugin {p['name']!r} from {p['distribution']}: {p['reason']}", err=True)
    if listing["problems"]:
        sys.exit(1)


@cli.command()
@click.argument("data", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--model", default="pool2011", show_default=True,
              help="Pilot model: a preset, or a preset with effects (base+effect, e.g. visual-lead+target_feedforward).")
@click.option("--estimator", type=click.Choice(["fast", "paper"]), default="fast", show_default=True)
@click.option("--window", type=float, help="Measurement window, s (default: the file's metadata, else the last "
              "whole periods of the forcing, else all).")
@click.option("--group", metavar="NAME", help="MATLAB struct whose fields overlay the top level.")
@click.option("--validate", "validate", type=click.Path(dir_okay=False), help="Also evaluate the fit on this file.")
@click.option("--validate-group", metavar="NAME", help="Struct for the --validate file.")
@click.option("--initial", type=click.Choice(["auto", "zero", "periodic"]), default="auto", show_default=True,
              help="Initial conditions of the model's response (see docs).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--time-varying", "time_varying", metavar="LIST",
              help="Gains that change by a sigmoid over the window, e.g. K_pv,K_pm: each is estimated as "
              "NAME.before, NAME.after, NAME.midpoint (s) and NAME.rate (1/s).")
@click.option("--controlled-element", metavar="EXPR", help="H_c(s), overriding the file's metadata "
              f"(default: the metadata, else {defaults.CONTROLLED_ELEMENT}).")
@click.option("--stick-gain", type=float, help=f"K_du, overriding the file's metadata (default: the metadata, "
              f"else {defaults.STICK_GAIN}).")
@click.option("--json", "as_json", is_flag=True, help="One JSON object per DATA file, one per line.")
@click.option("-o", "--output", type=click.Path(), help="Also write the JSON lines to this .json/.jsonl file; any "
              "other name is a folder for an HTML page with Bode figures of the fits (and fits.jsonl).")
@_errors
def identify(data, model, estimator, window, group, validate, validate_group, initial, seed, time_varying,
             controlled_element, stick_gain, as_json, output) -> None:
    """Estimate pilot-model parameters from measured e, x and u (maximum likelihood, output error)."""
    from pilotsim.identify import identify_file
    from pilotsim.io import atomic_write, check_writable

    if window is not None and not window > 0:
        raise click.UsageError(f"--window must be positive, got {window:g}")
    varying = [v.strip() for v in time_varying.split(",") if v.strip()] if time_varying is not None else None
    if varying is not None and not varying:
        raise click.UsageError("--time-varying needs at least one parameter name, e.g. K_pv,K_pm")
    if varying and output and Path(output).suffix.lower() not in (".json", ".jsonl"):
        raise click.UsageError("-o DIR (the Bode page) is for time-invariant fits; with --time-varying write "
                               "the fits with -o FILE.json")
    if output:
        check_writable(output, directory=Path(output).suffix.lower() not in (".json", ".jsonl"))
    rows = []
    file_fits = []
    for path in data:
        file_fit = identify_file(path, model, estimator=estimator, window=window, group=group, validate_on=validate,
                                 validate_group=validate_group, seed=seed, initial=initial, time_varying=varying,
                                 controlled_element=controlled_element, stick_gain=stick_gain)
        file_fits.append(file_fit)
        for note in file_fit.fit.warnings:
            click.echo(f"warning: {path}: {note}", err=True)
        row = file_fit.row()
        rows.append(row)
        if as_json:
            click.echo(json.dumps(row))
        else:
            console.print_fit(row)
    if output and Path(output).suffix.lower() not in (".json", ".jsonl"):
        from pilotsim.report.frf import write_identify_report

        path = write_identify_report(file_fits, output, group=group, window=window)
        if not as_json:
            click.echo(f"wrote {path}")
    elif output:
        text = "".join(json.dumps(r) + "\n" for r in rows).encode()
        atomic_write(Path(output), lambda fh: fh.write(text))


@cli.command()
@click.option("--ramps", metavar="LIST", help="Ramp rates, deg/s (default 0.5,1,3,10,inf).")
@click.option("--conditions", metavar="LIST", help="Conditions to run, e.g. NO,MS,R3.0 or ones defined in --config "
              "(default: the defined ones, else NO, MS and the ramps).")
@click.option("--realizations", type=int, help="Remnant realizations per condition (default 100).")
@click.option("--estimator", type=click.Choice(["fast", "paper"]), help="Estimator (default fast).")
@click.option("--workers", type=click.IntRange(min=1), help="Local worker processes (default: all cores).")
@click.option("--scheduler", metavar="ADDRESS", help="Dask scheduler, e.g. tcp://host:8786 (pilotsim[dask]).")
@click.option("--store", "store_path", default="pilotsim-results.sqlite", show_default=True,
              type=click.Path(dir_okay=False), help="SQLite results store; an existing one is resumed.")
@click.option("--new", is_flag=True, help="Replace an existing store instead of resuming it.")
@click.option("--seed", type=int, help="Sweep seed (default 0).")
@click.option("--config", "config_file", type=click.Path(dir_okay=False),
              help="TOML sweep config: ramps, select (or conditions = [...]), realizations, estimator, seed, "
              "[run], [ramp_params], [conditions.NAME]; options override it. --workers, --scheduler, --store "
              "and --new are options only.")
@_errors
def sweep(ramps, conditions, realizations, estimator, workers, scheduler, store_path, new, seed, config_file) -> None:
    """Monte-Carlo study: simulate and identify every (condition, realization) into a results store."""
    from pilotsim.sweep import SweepConfig, SweepInterrupted, run_sweep

    config = SweepConfig.merged(load_toml(config_file), ramps=ramps, select=conditions, realizations=realizations,
                                estimator=estimator, seed=seed)
    with console.ProgressBar("identifications") as update:
        try:  # run_sweep checks the store path and every condition before it writes
            summary = run_sweep(config, store_path, workers=workers, scheduler=scheduler, new=new, progress=update)
        except SweepInterrupted as exc:
            click.echo(str(exc), err=True)
            sys.exit(130)
    console.print_sweep(summary)


@cli.command()
@click.argument("store", default="pilotsim-results.sqlite", type=click.Path(dir_okay=False))
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), help="Write an HTML report here.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@_errors
def report(store, out_dir, as_json) -> None:
    """Bias, spread and normality of the estimates in a results store; figures with -o DIR."""
    from pilotsim.io import check_writable
    from pilotsim.report import load_sweep, summary_json, write_report

    if out_dir:
        check_writable(out_dir, directory=True)
    study = load_sweep(store)
    if as_json:
        click.echo(json.dumps(summary_json(study)))
    if out_dir:
        with console.ProgressBar("figures") as update:
            path = write_report(study, out_dir, progress=update)
        click.echo(f"wrote {path}")
    if not as_json and not out_dir:
        console.print_summary(study)


@cli.command()
@click.argument("data", type=click.Path(dir_okay=False))
@click.option("--model", default="pool2011", show_default=True, help="Base pilot model.")
@click.option("--effects", metavar="LIST", help="Candidate effects, comma-separated (default: all that apply).")
@click.option("--alpha", type=float, default=0.01, show_default=True, help="Significance level (corrected).")
@click.option("--max-steps", type=int, default=3, show_default=True, help="Effects added at most.")
@click.option("--window", type=float, help="Measurement window, s (default: the file's metadata, else the last "
              "whole periods of the forcing, else all).")
@click.option("--group", metavar="NAME", help="MATLAB struct whose fields overlay the top level.")
@click.option("--controlled-element", metavar="EXPR", help="H_c(s) if the file's metadata lack it (default 4/s^2).")
@click.option("--stick-gain", type=float, help="K_du if the file's metadata lack it (default 0.2865).")
@click.option("--validate", "validate", type=click.Path(dir_okay=False),
              help="Also evaluate every step's model, without refitting, on this run.")
@click.option("--validate-group", metavar="NAME", help="Struct for the --validate file.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--display", type=click.Choice(["compensatory", "pursuit", "preview"]),
              help="The experiment's display (overrides the file's metadata).")
@click.option("--motion/--no-motion", default=None, help="Whether the simulator moved (overrides the file's metadata).")
@click.option("--json", "as_json", is_flag=True, help="Print the diagnosis as one JSON object.")
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), help="Write an HTML report here.")
@_errors
def diagnose(data, model, effects, alpha, max_steps, window, group, controlled_element, stick_gain, validate,
             validate_group, seed, display, motion, as_json, out_dir) -> None:
    """Find what a model misses in measured data, add it, and show the gap shrink."""
    from rich.console import Console

    from pilotsim.diagnose import diagnose_file
    from pilotsim.io import check_writable

    if out_dir:
        check_writable(out_dir, directory=True)
    names = [e.strip() for e in effects.split(",") if e.strip()] if effects else None
    with Console(stderr=True).status("fitting the base model") as status:
        result = diagnose_file(data, model, group=group, validate_on=validate, validate_group=validate_group,
                               effects=names, alpha=alpha, max_steps=max_steps, window=window, seed=seed,
                               controlled_element=controlled_element, stick_gain=stick_gain, display=display,
                               motion=motion, progress=status.update)
    for message in result.warnings:
        click.echo(f"warning: {message}", err=True)
    from pilotsim.report.diagnosis import write_diagnosis_report

    _show(result.to_json() if as_json else None, lambda: console.print_diagnosis(result), out_dir,
          lambda out: write_diagnosis_report(result, out))


@cli.command()
@click.argument("data", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--model", metavar="NAME", help="Model whose channels are estimated (default: the experiment's: "
              "visual-lead+target_feedforward for a pursuit or preview display, pool2011 with motion, else visual-lead).")
@click.option("--fit", "fits", type=click.Path(dir_okay=False), help="identify's JSON lines: draw the file's fit.")
@click.option("--identify", "do_identify", is_flag=True, help="Fit the model in the same call and draw it.")
@click.option("--group", metavar="NAME", help="MATLAB struct whose fields overlay the top level.")
@click.option("--average", is_flag=True, help="Average all DATA files (one condition) into one estimate.")
@click.option("--periods", type=int, help="Periods of the forcing per window to average (default: all whole ones).")
@click.option("--window", type=float, help="Measurement window, s (default: the file's metadata, else the last "
              "whole periods of the forcing, else all).")
@click.option("--controlled-element", metavar="EXPR", help="H_c(s) for the margins (default: the file's metadata, "
              f"else {defaults.CONTROLLED_ELEMENT}).")
@click.option("--stick-gain", type=float, help=f"K_du (default: the file's metadata, else {defaults.STICK_GAIN:g}).")
@click.option("--json", "as_json", is_flag=True, help="One JSON object per DATA file, one per line.")
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), help="Write Bode figures and an HTML page here.")
@_errors
def frf(data, model, fits, do_identify, group, average, periods, window, controlled_element, stick_gain, as_json,
        out_dir) -> None:
    """Pilot frequency responses at the forcing frequencies, the fitted model through them, margins."""
    from pilotsim.frf import frf_files

    if fits and do_identify:
        raise click.UsageError("use --fit or --identify, not both")
    if periods is not None and periods < 1:
        raise click.UsageError(f"--periods must be at least 1, got {periods}")
    if out_dir:
        from pilotsim.io import check_writable

        check_writable(out_dir, directory=True)  # before the work, not after it
    results = frf_files(data, model=model, fits=fits, identify=do_identify, group=group, average=average,
                        window=window, periods=periods, controlled_element=controlled_element, stick_gain=stick_gain)
    if out_dir:
        from pilotsim.report.frf import write_frf_report

        path = write_frf_report(results, out_dir)
    for r in results:
        if as_json:
            click.echo(json.dumps(r.to_json()))
        else:
            console.print_frf(r)
    if out_dir and not as_json:
        click.echo(f"wrote {path}")


@cli.command()
@click.option("--conditions", metavar="LIST", help="Conditions to predict, built in or defined in --config "
              "(default: the config's, else NO, MS and the ramps).")
@click.option("--config", "config_file", type=click.Path(dir_okay=False),
              help="TOML sweep config ([conditions.NAME], [run]; [design] for --optimize).")
@click.option("--model", metavar="NAME", help="Pilot model preset (default: pool2011).")
@click.option("--param", multiple=True, metavar="KEY=VALUE", help="True pilot parameter, e.g. K_pv=1.3; repeatable.")
@click.option("--compare", "compare", type=click.Path(dir_okay=False),
              help="Set the prediction beside the Monte-Carlo spread of this sweep store.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
@click.option("--optimize", is_flag=True, help="Search forcing-function numbers for the lowest predicted criterion.")
@click.option("--vary", multiple=True, metavar="KEY=LOW:HIGH",
              help="With --optimize: a number to search, e.g. target.rate=1:20 or disturbance.amplitudes.3=0.01:5.")
@click.option("--start", metavar="COND", help="With --optimize: the condition to start from (default Rinf).")
@click.option("--reference", metavar="COND", help="With --optimize: variances may not exceed this condition's "
              "(default: the best paper condition).")
@click.option("--focus", metavar="LIST", help="With --optimize: parameters of the criterion, e.g. T_L,K_pm (default all).")
@click.option("--name", metavar="NAME", help="With --optimize: the designed condition's name (default OPT).")
@click.option("--max-seconds", type=float, help="With --optimize: time budget, s (default 100).")
@click.option("-o", "--output", type=click.Path(dir_okay=False), help="With --optimize: write the sweep config (TOML).")
@_errors
def design(conditions, config_file, model, param, compare, as_json, optimize, vary, start, reference, focus, name,
           max_seconds, output) -> None:
    """Predicted standard deviation of every parameter per condition, without Monte Carlo."""
    from pilotsim.design import compare_conditions, optimize_design, predict_conditions

    if optimize and (compare or conditions):
        raise click.UsageError("--compare and --conditions do not apply to --optimize (it searches from --start "
                               "against --reference; compare its output with `pilotsim design --config FILE --compare`)")
    if optimize:
        params = parse_pairs(param, "--param") if param else None
        with console.ProgressBar("designs evaluated") as update:
            result = optimize_design(load_toml(config_file), vary=list(vary), start=start, reference=reference,
                                     focus=focus, name=name, max_seconds=max_seconds, model=model, params=params,
                                     output=output, progress=lambda s: update(s.evaluations, s.max_evaluations))
        console.print_optimize(result, as_json, output)
        if result.interrupted:
            sys.exit(130)  # as sweep after Ctrl-C; the best design so far is shown (and written with -o)
        return
    if vary or start or reference or focus or name or max_seconds is not None or output:
        raise click.UsageError("--vary, --start, --reference, --focus, --name, --max-seconds and -o need --optimize")
    names = [c.strip() for c in conditions.split(",") if c.strip()] if conditions else None
    params = parse_pairs(param, "--param") if param else None
    if compare:
        console.print_design(compare_conditions(compare, load_toml(config_file), conditions=names, model=model,
                                                params=params), as_json)
    else:
        console.print_design(predict_conditions(load_toml(config_file), conditions=names, model=model,
                                                params=params), as_json)


@cli.command()
@click.argument("plan", type=click.Path(dir_okay=False))
@click.option("--subject", required=True, metavar="ID", help="Subject ID: letters, digits, '-' and '_' (names a folder in --out).")
@click.option("--out", "out_dir", required=True, metavar="DIR",
              help="Study folder: runs go to DIR/ID/, the study file to DIR/study.toml.")
@click.option("--port", type=int, default=0, show_default=True, help="Port on 127.0.0.1 (0: a free one).")
@click.option("--no-browser", is_flag=True, help="Do not open the page in a browser.")
@_errors
def experiment(plan, subject, out_dir, port, no_browser) -> None:
    """Run a tracking experiment with a person in the browser, recorded into a study folder."""
    from pilotsim.experiment import run_experiment

    summary = run_experiment(plan, subject, out_dir, port=port, open_browser=not no_browser, echo=click.echo)
    click.echo(summary.text)


@cli.group()
def study() -> None:
    """A multi-subject study from its trial files: run it into a store, then report it."""


@study.command("run")
@click.argument("study_file", metavar="STUDY.toml", type=click.Path(dir_okay=False))
@click.option("--data", "data_dir", type=click.Path(file_okay=False),
              help="Folder the study's globs search (default: the study file's folder).")
@click.option("--store", "store_path", default="pilotsim-study.sqlite", show_default=True,
              type=click.Path(dir_okay=False), help="The study's results store (resumed if it exists).")
@click.option("--workers", type=click.IntRange(min=1), help="Local worker processes (default: one per core).")
@click.option("--scheduler", metavar="ADDRESS", help="Run on this Dask scheduler instead (pilotsim[dask]).")
@click.option("--new", is_flag=True, help="Replace the store instead of resuming it.")
@_errors
def study_run(study_file, data_dir, store_path, workers, scheduler, new) -> None:
    """Identify every trial, estimate its frequency responses (and diagnose it where the study file
    asks), into a crash-safe, resumable store."""
    from pilotsim.study import Study, StudyInterrupted

    if workers is not None and scheduler is not None:
        raise click.UsageError("give --workers or --scheduler, not both")
    st = Study(study_file, data=data_dir, store=store_path)
    with console.ProgressBar("files") as update:
        try:
            run = st.run(workers=workers, scheduler=scheduler, new=new, progress=update)
        except StudyInterrupted as exc:
            click.echo(str(exc), err=True)
            sys.exit(130)
    click.echo(f"{run.store}: {run.files} files ({run.already_done} already there, {run.ran} run now, "
               f"{run.trials} trials analysed now); pilotsim study report {run.store}")


@study.command("report")
@click.argument("store", default="pilotsim-study.sqlite", type=click.Path(dir_okay=False))
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False),
              help="Write the HTML report, trials.csv, subjects.csv and summary.json here.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as one JSON object.")
@_errors
def study_report(store, out_dir, as_json) -> None:
    """Every measure per condition across subjects with the condition effect's test, and the pooled
    frequency responses."""
    from pilotsim.study import load_results

    if out_dir:
        from pilotsim.files import check_writable

        check_writable(out_dir, directory=True)
    results = load_results(store)
    summary = results.summary()
    if as_json:
        click.echo(json.dumps(summary.to_json()))
    else:
        console.print_study(summary)
    if out_dir:
        path = results.report(out_dir)
        if not as_json:
            click.echo(f"wrote {path}")


@cli.command()
@click.argument("data", type=click.Path(dir_okay=False))
@click.option("--model", default="pool2011", show_default=True, help="Linear pilot model (preset or preset+effects).")
@click.option("--parameters", metavar="LIST", help="Parameters to track, e.g. K_pv,K_pm (default: all).")
@click.option("--window", type=float, help="Measurement window, s (default: the file's metadata).")
@click.option("--group", metavar="NAME", help="MATLAB struct whose fields overlay the top level.")
@click.option("--block", type=float, default=0.2, show_default=True, help="The filter's time step, s.")
@click.option("--baseline/--no-baseline", default=True, show_default=True, help="Also run the recursive-ARX baseline.")
@click.option("--max-jumps", type=click.IntRange(min=0), default=4, show_default=True,
              help="Sudden changes (single large steps of a walk) looked for; 0: a Gaussian walk only.")
@click.option("--controlled-element", metavar="EXPR", help="H_c(s), overriding the file's metadata.")
@click.option("--stick-gain", type=float, help="K_du, overriding the file's metadata.")
@click.option("--json", "as_json", is_flag=True, help="Print the result as one JSON object.")
@click.option("-o", "--output", type=click.Path(), help="Write the HTML report, figure and track.json to this folder.")
@_errors
def track(data, model, parameters, window, group, block, baseline, max_jumps, controlled_element, stick_gain,
          as_json, output) -> None:
    """Track each pilot parameter over a run, with a confidence band, without an assumed shape."""
    from pilotsim.io import read_record
    from pilotsim.records import json_ready
    from pilotsim.track import track as track_record

    if window is not None and not window > 0:
        raise click.UsageError(f"--window must be positive, got {window:g}")
    names = [p.strip() for p in parameters.split(",") if p.strip()] if parameters is not None else None
    if names is not None and not names:
        raise click.UsageError("--parameters needs at least one name, e.g. K_pv,K_pm")
    if output:
        from pilotsim.files import check_writable

        check_writable(output, directory=True)
    record = read_record(data, group=group)
    result = track_record(record, model, parameters=names, window=window, block=block, baseline=baseline,
                          max_jumps=max_jumps, controlled_element=controlled_element, stick_gain=stick_gain,
                          file=str(data))
    for message in result.warnings:
        click.echo(f"warning: {message}", err=True)
    from pilotsim.report.track import write_track_report

    _show(json_ready(result.model_dump()) if as_json else None, lambda: console.print_track(result), output,
          lambda out: write_track_report(result, out))


def main() -> None:
    cli(prog_name="pilotsim")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
