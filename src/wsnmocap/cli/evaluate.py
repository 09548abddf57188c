"""``wsnmocap eval`` (strategies × loss profiles × trials × seeds) and ``wsnmocap sweep`` (parameter grids).

Thin by design: the work is in :mod:`wsnmocap.evaluation`; this module parses
options, shows progress, prints tables and writes files. The command objects
are :data:`eval_command` and :data:`sweep_command`.
"""

from __future__ import annotations

import os
import shlex
import sys
import time
from pathlib import Path

import click

from ._common import CONTEXT as _CONTEXT

__all__ = ["eval_command", "sweep_command", "DEFAULT_PROFILES"]

#: The loss profiles evaluated by default: none, and about 5 %, 10 % and 20 %
#: Gilbert–Elliott loss in bursts of mean 2, 4 and 8 packets.
DEFAULT_PROFILES = "none;ge:p=0.026,r=0.5;ge:p=0.028,r=0.25;ge:p=0.031,r=0.125"

#: The profile the goal check and the sweep's "best" cell use when present.
TEN_PERCENT = "ge:p=0.028,r=0.25"

_FILTER_OPTIONS = (
    # (option, parameter, filter, help)
    ("--beta", "beta", "madgwick", "Madgwick gain β, rad/s [default: 0.1, the filter's]."),
    ("--kp", "kp", "mahony", "Mahony proportional gain, rad/s [default: 1.0]."),
    ("--ki", "ki", "mahony", "Mahony integral gain, rad/s² [default: 0.01]."),
    ("--gyr-noise", "gyr_noise", "ekf", "EKF gyro noise, rad/s [default: 0.05]."),
    ("--acc-noise", "acc_noise", "ekf", "EKF accelerometer direction noise [default: 0.15]."),
    ("--mag-noise", "mag_noise", "ekf", "EKF magnetometer direction noise [default: 0.3]."),
)


def _bad(ctx, param, exc):
    raise click.BadParameter(str(exc), ctx=ctx, param=param) from None


def _rate_cb(ctx, param, value):
    from ..evaluation import parse_rate

    try:
        return parse_rate(value)
    except ValueError as exc:
        _bad(ctx, param, exc)


def _profiles_cb(ctx, param, value):
    from ..evaluation import parse_profiles

    texts = list(value) if value else [DEFAULT_PROFILES]
    try:
        return parse_profiles(texts)
    except ValueError as exc:
        _bad(ctx, param, exc)


def _seeds_cb(ctx, param, value):
    from ..evaluation import parse_seeds

    try:
        return parse_seeds(value)
    except ValueError as exc:
        _bad(ctx, param, exc)


def _params_cb(ctx, param, value):
    from ..evaluation import parse_axis

    out = {}
    for text in value or ():
        try:
            name, vals = parse_axis(text)
        except ValueError as exc:
            _bad(ctx, param, exc)
        if len(vals) != 1:
            _bad(ctx, param, f"{text!r}: --param takes one value (use sweep --grid for several)")
        if name in out:
            _bad(ctx, param, f"parameter {name!r} given twice")
        out[name] = vals[0]
    return out


def _grid_cb(ctx, param, value):
    from ..evaluation import parse_axis

    axes = []
    for text in value or ():
        try:
            axes.append(parse_axis(text))
        except ValueError as exc:
            _bad(ctx, param, exc)
    names = [n for n, _ in axes]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        _bad(ctx, param, f"grid parameter given twice: {', '.join(dup)}")
    return axes


def _jobs_default() -> int:
    return max(1, os.cpu_count() or 1)


def _common_options(fn):
    """Options shared by eval and sweep (applied bottom-up, so listed here in reverse help order)."""
    opts = [
        click.option("--trials", default="all", show_default=True, metavar="NAMES",
                     help="'all' or comma-separated BROAD trial names (unambiguous prefixes such as '02' work)."),
        click.option("--data", "data", type=click.Path(file_okay=False, path_type=Path), default=None,
                     help="Folder with the BROAD .hdf5 files and trials.json [default: wsnmocap.io.broad_data_dir()]."),
        click.option("--rate", default="50", show_default=True, callback=_rate_cb, metavar="HZ|native",
                     help="Resample every trial to this rate (wsnmocap.resample), or 'native' (285.7 Hz)."),
        click.option("--samples-per-packet", type=click.IntRange(min=1), default=6, show_default=True,
                     help="Samples carried by one radio packet."),
        click.option("--packet-format", "packet_format", type=click.Choice(["v1", "v2"]), default="v1",
                     show_default=True,
                     help="v1: the trial's samples; v2: the real v2 path (node integration at the native rate, "
                          "wire v2, decode; needed by the bridge and bridge+fill strategies)."),
        click.option("--profiles", "profiles", multiple=True, callback=_profiles_cb, metavar="LIST",
                     help="Loss profiles, ';'-separated and/or repeated option "
                          f"[default: '{DEFAULT_PROFILES}'].") ,
        click.option("--seeds", default="5", show_default=True, callback=_seeds_cb, metavar="N|LIST",
                     help="N (seeds 0..N-1), a comma list 0,3,7 or a range 2-6. The loss of a run is drawn from "
                          "SeedSequence(seed, spawn_key=(trial, profile)): every strategy sees the same losses."),
        click.option("--filter", "filter_name", type=click.Choice(["madgwick", "mahony", "ekf", "vqf", "basicvqf"]),
                     default="madgwick", show_default=True,
                     help="Fusion filter of the strategies ('ekf' strategies always run on the EKF; "
                          "STRATEGY@FILTER overrides per strategy)."),
    ]
    for flag, name, filt, hlp in _FILTER_OPTIONS:
        opts.append(click.option(flag, name, type=float, default=None, help=hlp))
    opts += [
        click.option("--param", "params", multiple=True, callback=_params_cb, metavar="NAME=VALUE",
                     help="Set any recovery or filter parameter, repeatable: rho=4, tau=1, gap_output=predict, "
                          "gain_boost=100, gain_decay=0.5, gap_rate=1.0, ... (see wsnmocap.hybrid.RecoverySettings)."),
        click.option("--single-frame", default="triad", show_default=True,
                     help="Single-frame estimator of the blend (triad, quest, svd, fqa, davenport)."),
        click.option("--window", type=click.FloatRange(min=0, min_open=True), default=2.0, show_default=True,
                     help="Post-gap window after each gap, s (post-gap RMSE, recovery)."),
        click.option("--tolerance", type=click.FloatRange(min=0), default=2.0, show_default=True,
                     help="Recovered when within this many degrees of the lossless run's error."),
        click.option("--jobs", type=click.IntRange(min=1), default=None,
                     help="Local worker processes [default: the number of CPUs]."),
        click.option("--scheduler", default=None, metavar="tcp://HOST:PORT",
                     help="Run the cells on this Dask scheduler (dask.distributed) instead of local processes."),
        click.option("--fresh", is_flag=True,
                     help="Recompute every cell (default: cells already stored in OUT/cells.jsonl are reused)."),
        click.option("--no-plots", is_flag=True, help="Skip the PNG figures."),
    ]
    for o in reversed(opts):
        fn = o(fn)
    return fn


def _console():
    from rich.console import Console

    console = Console()
    if not console.is_terminal:
        console = Console(width=150)
    return console


def _build(ctx, strategies, filter_name, params, single_frame, filter_values):
    """Methods from the options; click errors naming the option at fault."""
    from ..evaluation import FILTER_PARAMS, SETTINGS_PARAMS, parse_methods
    from ..evaluation.methods import default_strategies
    from ..hybrid import RecoverySettings

    opts = {"madgwick": {}, "mahony": {}, "ekf": {}, "vqf": {}, "basicvqf": {}}
    for name, value in filter_values.items():
        if value is not None:
            opts[FILTER_PARAMS[name][0]][name] = value
    for name, value in params.items():
        if name in FILTER_PARAMS:
            opts[FILTER_PARAMS[name][0]][name] = value
    settings_kw = {k: v for k, v in params.items() if k in SETTINGS_PARAMS}
    try:
        settings = RecoverySettings(**settings_kw)
    except ValueError as exc:
        raise click.BadParameter(str(exc), ctx=ctx, param_hint="--param") from None
    text = strategies if strategies else ",".join(default_strategies(filter_name))
    try:
        return parse_methods(text, default_filter=filter_name, filter_options=opts, settings=settings,
                             single_frame=single_frame)
    except ValueError as exc:
        hint = "--single-frame" if "single_frame" in str(exc) else ("--strategies" if strategies or "strategy" in str(exc) else "--param")
        raise click.BadParameter(str(exc), ctx=ctx, param_hint=hint) from None


def _with_rows(strategies, filter_name, extra) -> str:
    """The strategy list (given or default) plus the extra rows (offline, bounds) not already in it."""
    from ..evaluation.methods import default_strategies

    base = [t.strip() for t in (strategies.split(",") if strategies else default_strategies(filter_name)) if t.strip()]
    return ",".join(base + [e for e in extra if e not in base])


def _sources(ctx, trials, data):
    from ..evaluation import group_order, resolve_trials
    from ..io import broad_data_dir

    d = data if data is not None else broad_data_dir()
    if d is None:
        raise click.UsageError("no BROAD data folder found: pass --data DIR or set WSNMOCAP_BROAD", ctx=ctx)
    try:
        srcs = resolve_trials(trials, d)
    except ValueError as exc:
        raise click.BadParameter(str(exc), ctx=ctx, param_hint="--trials") from None
    return srcs, group_order(d), Path(d)


def _run(console, ctx, **kw):
    """run_evaluation with a rich progress bar; clean message on Ctrl-C."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from ..evaluation import run_evaluation

    progress = Progress(TextColumn("[progress.description]{task.description}"), BarColumn(), MofNCompleteColumn(),
                        TimeElapsedColumn(), TimeRemainingColumn(), console=console, transient=True)
    task = progress.add_task("cells", total=None)

    def tick(done, total):
        progress.update(task, completed=done, total=total)

    try:
        with progress:
            return run_evaluation(progress=tick, **kw)
    except KeyboardInterrupt:
        out = kw.get("out")
        console.print(f"[yellow]interrupted[/yellow]; finished cells are kept in {out}/cells.jsonl — "
                      "run the same command again to resume")
        ctx.exit(130)
    except (ValueError, RuntimeError, OSError) as exc:
        raise click.ClickException(str(exc)) from None


def _command_line(name: str) -> str:
    """The command as typed, for the summary (empty when not run from a command line)."""
    argv = list(sys.argv)
    if name not in argv[1:]:
        return ""
    args = argv[argv.index(name, 1) + 1:]
    return f"wsnmocap {name} " + " ".join(shlex.quote(a) for a in args)


def _print_tables(console, result, profiles):
    from ..evaluation.summaries import rich_group_table, rich_overview

    console.print(rich_overview(result.group_rows, "all_trials"))
    for p in profiles:
        if any(r["profile"] == p and r.get("n_events") for r in result.group_rows):
            console.print(rich_group_table(result.group_rows, p, "post_gap_rmse_deg",
                                           title=f"post-gap RMSE (deg) per group, {p} (best in bold)"))
    if TEN_PERCENT in profiles:
        console.print(rich_group_table(result.group_rows, TEN_PERCENT, "total_rmse_deg",
                                       title=f"total RMSE (deg) per group, {TEN_PERCENT}"))


def _where(rep) -> str:
    if rep.backend == "stored":
        return "all stored"
    return f"{rep.backend}, {rep.workers} worker{'s' if rep.workers != 1 else ''}"


def _goal_table(rows):
    from rich import box
    from rich.table import Table

    table = Table(title=f"goal at {TEN_PERCENT}: post-gap RMSE below both hold and slerp in every group, "
                        "total RMSE ≤ 2× the same filter without loss", box=box.SIMPLE_HEAD, pad_edge=False)
    for h in ("method", "groups beaten", "worst post-gap margin", "worst total/no-loss", "goal"):
        table.add_column(h, justify="left" if h == "method" else "right", no_wrap=True)
    for g in rows:
        table.add_row(g["label"], f"{g['beaten']}/{g['n_groups']}",
                      f"{g['worst_margin_deg']:+.2f}° ({g['worst_margin_group']})",
                      f"{g['worst_ratio']:.2f}× ({g['worst_ratio_group']})", "met" if g["passed"] else "not met")
    return table


@click.command("eval", context_settings=_CONTEXT)
@_common_options
@click.option("--strategies", default=None, metavar="LIST",
              help="Comma-separated strategies, each STRATEGY or STRATEGY@FILTER, e.g. 'hold,slerp,interp+slerp,"
                   "ekf+slerp@ekf' [default: hold, slerp, slerp-output, dt-stretch, interp, adaptive-gain, "
                   "ekf (on the EKF), interp+slerp, gated, interp+gated, interp+window; for --filter ekf also ekf+slerp, "
                   "ekf+gated; plus the reference row bound:true-reseed].")
@click.option("--offline", is_flag=True, default=False,
              help="Also score offline smoothing of each run (wsnmocap.offline: forward and backward passes of "
                   "the filter restarted at each gap end from the samples after it, gaps filled by SO(3) Hermite interpolation) and its reference bound:true-fill.")
@click.option("--bounds/--no-bounds", default=True, show_default=True,
              help="Add the reference rows that use the ground truth (bound:true-reseed; with --offline also "
                   "bound:true-fill). Labelled as bounds, never ranked as methods.")
@click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path), default=Path("wsnmocap-eval"),
              show_default=True, help="Output folder: cells.jsonl, runs.csv/json, trials.csv, groups.csv/json, "
                                      "curves.json, summary.md and PNG figures.")
@click.pass_context
def eval_command(ctx, trials, data, rate, samples_per_packet, packet_format, profiles, seeds, filter_name, beta, kp, ki, gyr_noise,
                 acc_noise, mag_noise, params, single_frame, window, tolerance, jobs, scheduler, fresh, no_plots,
                 strategies, offline, bounds, out):
    """Evaluate recovery strategies on recorded trials under packet loss.

    Every strategy runs on every trial (BROAD, resampled to --rate, cut into
    --samples-per-packet packets) under every loss profile and seed. Errors are
    against the optical ground truth, RMSE over BROAD 'movement' samples (NaN
    truth skipped): total, heading, inclination, in-gap, post-gap (--window s
    after each gap), recovery time, peak post-gap error, jerk ratio. Per-run,
    per-trial and per-group results go to --out as CSV and JSON, with figures.
    Finished runs are stored as they complete; an interrupted evaluation
    resumes where it stopped.
    """
    from ..evaluation import EvalOptions
    from ..evaluation.report import write_summary

    console = _console()
    t0 = time.perf_counter()
    srcs, order, data_dir = _sources(ctx, trials, data)
    extra = (["offline"] if offline else []) + (["bound:true-reseed"] if bounds else []) + (
        ["bound:true-fill"] if bounds and offline else [])
    listed = strategies if strategies else None
    methods = _build(ctx, _with_rows(listed, filter_name, extra), filter_name, params, single_frame,
                     dict(beta=beta, kp=kp, ki=ki, gyr_noise=gyr_noise, acc_noise=acc_noise, mag_noise=mag_noise))
    n = len(srcs) * len(profiles) * len(seeds) * len(methods)
    console.print(f"{len(srcs)} trials × {len(profiles)} profiles × {len(seeds)} seeds × {len(methods)} strategies "
                  f"= {n} runs at {rate if rate == 'native' else f'{rate:g} Hz'}, {samples_per_packet} samples/packet")
    result = _run(console, ctx, trials=srcs, methods=methods, profiles=profiles, seeds=seeds, rate=rate,
                  samples_per_packet=samples_per_packet, packet_format=packet_format,
                  options=EvalOptions(window=window, tolerance_deg=tolerance),
                  out=out, resume=not fresh, jobs=jobs or _jobs_default(), scheduler=scheduler, group_order=order,
                  curve_groups=("all_trials", "undisturbed", "disturbed"),
                  meta={"command": _command_line("eval"), "data": str(data_dir)})
    t_run = time.perf_counter() - t0
    _print_tables(console, result, profiles)
    files = result.write(out, plots=not no_plots)
    from ..evaluation.report import goal_rows

    goal = goal_rows(result, TEN_PERCENT)
    write_summary(out / "summary.md", result, goal=goal)
    if goal:
        console.print(_goal_table(goal))
    rep = result.report
    console.print(f"{rep.computed} runs computed, {rep.reused} reused from {out / 'cells.jsonl'} "
                  f"({_where(rep)}) in {t_run:.1f} s; {len(files) + 2} files in {out}", style="dim")


@click.command("sweep", context_settings=_CONTEXT)
@_common_options
@click.option("--grid", "grid", multiple=True, required=True, callback=_grid_cb, metavar="NAME=V1,V2,...",
              help="A grid axis, repeatable: rho=1,2,4,8, tau=1,2, beta=0.05:0.3:0.05, gain_boost=..., gain_decay=..., "
                   "gap_rate=..., gyr_noise=..., acc_noise=..., mag_noise=...; with --packet-format v2 the history "
                   "layout: history_spans=1/1/2/2/4,1/1/1/1/1/1 (packets per entry), history_exp_bits=1,2; "
                   "the grid is their product.")
@click.option("--strategies", default="slerp", show_default=True, metavar="LIST",
              help="Strategies swept (each at every grid point); STRATEGY@FILTER as for eval.")
@click.option("--baselines", default="hold,bound:true-reseed", show_default=True, metavar="LIST",
              help="Strategies run once (not swept) for comparison; '' for none.")
@click.option("--metric", type=click.Choice(["post_gap_rmse_deg", "total_rmse_deg", "gap_rmse_deg",
                                             "mean_recovery_time_s", "heading_rmse_deg", "inclination_rmse_deg"]),
              default="post_gap_rmse_deg", show_default=True, help="Metric ranking the grid points and in heat maps.")
@click.option("--group", "group", default="all_trials", show_default=True, help="BROAD group ranking the grid points.")
@click.option("--heatmap", default=None, metavar="X,Y",
              help="Grid axes of the heat map [default: rho,tau when both are swept, else the first two axes].")
@click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path), default=Path("wsnmocap-sweep"),
              show_default=True, help="Output folder: cells.jsonl (resumable), sweep.csv, groups.csv/json, heat maps.")
@click.pass_context
def sweep_command(ctx, trials, data, rate, samples_per_packet, packet_format, profiles, seeds, filter_name, beta, kp, ki, gyr_noise,
                  acc_noise, mag_noise, params, single_frame, window, tolerance, jobs, scheduler, fresh, no_plots,
                  grid, strategies, baselines, metric, group, heatmap, out):
    """Sweep strategy and filter parameters over a grid, to choose defaults and show sensitivity.

    Every strategy of --strategies runs at every point of the --grid product
    on every trial, profile and seed (same metrics as eval); --baselines run
    once for comparison. Cells run on local processes (--jobs) or on a Dask
    cluster (--scheduler tcp://host:port) with identical results, and are
    stored in OUT/cells.jsonl as they finish: stopping and re-running the same
    command computes only the missing cells.
    """
    from ..evaluation import EvalOptions, grid_methods
    from ..evaluation.report import write_sweep_summary

    console = _console()
    t0 = time.perf_counter()
    srcs, order, data_dir = _sources(ctx, trials, data)
    fv = dict(beta=beta, kp=kp, ki=ki, gyr_noise=gyr_noise, acc_noise=acc_noise, mag_noise=mag_noise)
    swept = _build(ctx, strategies, filter_name, params, single_frame, fv)
    try:
        methods = grid_methods(swept, grid)
    except ValueError as exc:
        raise click.BadParameter(str(exc), ctx=ctx, param_hint="--grid") from None
    if baselines.strip():
        base = _build(ctx, baselines, filter_name, params, single_frame, fv)
        methods = base + methods
    names = [n for n, _ in grid]
    if heatmap:
        axes = [a.strip().lower() for a in heatmap.split(",")]
        if len(axes) != 2 or any(a not in names for a in axes):
            raise click.BadParameter(f"{heatmap!r}: give two swept axes X,Y out of {', '.join(names)}",
                                     ctx=ctx, param_hint="--heatmap")
    elif "rho" in names and "tau" in names:
        axes = ["rho", "tau"]
    else:
        axes = names[:2] if len(names) >= 2 else None
    n = len(srcs) * len(profiles) * len(seeds) * len(methods)
    console.print(f"{len(methods)} methods ({len(methods) - (len(base) if baselines.strip() else 0)} grid cells) × "
                  f"{len(srcs)} trials × {len(profiles)} profiles × {len(seeds)} seeds = {n} runs")
    result = _run(console, ctx, trials=srcs, methods=methods, profiles=profiles, seeds=seeds, rate=rate,
                  samples_per_packet=samples_per_packet, packet_format=packet_format,
                  options=EvalOptions(window=window, tolerance_deg=tolerance),
                  out=out, resume=not fresh, jobs=jobs or _jobs_default(), scheduler=scheduler, group_order=order,
                  curve_groups=(), meta={"command": _command_line("sweep"), "data": str(data_dir), "grid": dict(grid)})
    t_run = time.perf_counter() - t0
    summary = write_sweep_summary(out, result, metric=metric, group=group, axes=axes, plots=not no_plots,
                                  console=console)
    rep = result.report
    console.print(f"{rep.computed} runs computed, {rep.reused} reused from {out / 'cells.jsonl'} "
                  f"({_where(rep)}) in {t_run:.1f} s; results in {out} ({', '.join(summary)})", style="dim")
