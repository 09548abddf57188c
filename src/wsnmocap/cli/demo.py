"""``wsnmocap demo`` (the paper's experiment) and ``wsnmocap profile``.

Thin by design: the work is in :mod:`wsnmocap.experiments`, :mod:`wsnmocap.experiments.report`
and :mod:`wsnmocap.loss`; this module parses options, prints and times.
"""

from __future__ import annotations

import time
from pathlib import Path

import click


__all__ = ["demo", "profile"]

from ._common import CONTEXT as _CONTEXT

#: Strategies of ``demo --quick`` unless --strategies is given.
QUICK_STRATEGIES = "hold,slerp"


def _profile_option(ctx, param, value):
    from ..experiments import check_profile

    try:
        return check_profile(value)
    except ValueError as exc:
        raise click.BadParameter(f"{value!r}: {exc}", ctx=ctx, param=param) from None


def _strategies_option(ctx, param, value):
    if value is None:
        return None
    from ..experiments import method_specs

    try:
        method_specs(value)
    except ValueError as exc:
        raise click.BadParameter(f"{value!r}: {exc}", ctx=ctx, param=param) from None
    return [s.strip() for s in value.split(",") if s.strip()]


@click.command(context_settings=_CONTEXT)
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seed of the sensor noise and biases (and of random loss models).")
@click.option("--loss", "loss", default="burst:at=80,packets=4", show_default=True, callback=_profile_option,
              help="Loss profile of the humerus stream, e.g. 'burst:at=80,packets=4', 'bernoulli:0.05', "
                   "'ge:p=0.028,r=0.25', 'none'.")
@click.option("--strategies", default=None, callback=_strategies_option, metavar="LIST",
              help="Comma-separated recovery strategies to compare, e.g. 'hold,slerp,interp+slerp' "
                   "[default: every strategy plus interp+slerp; with --quick: hold,slerp]. The single-frame "
                   "method and a lossless reference always run.")
@click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path), default=Path("wsnmocap-demo"),
              show_default=True, help="Output folder for report.md, table.csv, results.json and figures/.")
@click.option("--quick", is_flag=True, help="Smaller run: hold and slerp only, no Section II analogue, lower-resolution figures.")
def demo(seed, loss, strategies, out, quick):
    """Run the paper's arm-extension experiment and write a report.

    Simulates humerus and forearm nodes at 50 Hz (the paper's sensor platform)
    performing a 90° arm extension with the elbow straight, loses humerus
    packets by --loss, runs every method on the same data, prints the
    elbow-angle table and writes figures, report.md, table.csv and
    results.json to --out.
    """
    from ..experiments import run_arm_extension
    from ..experiments.report import write_report

    console = _console()
    t0 = time.perf_counter()
    if quick and strategies is None:
        strategies = QUICK_STRATEGIES.split(",")
    with console.status("simulating and estimating (first run compiles the numba kernels)..."):
        result = run_arm_extension(seed=seed, profile=loss, strategies=strategies, section2=not quick)
    t_run = time.perf_counter() - t0
    with console.status("writing figures and report..."):
        report = write_report(result, out, dpi=80 if quick else 110)
    t_total = time.perf_counter() - t0

    console.print(_rich_table(result))
    if result.section2 is not None:
        console.print(_rich_section2(result.section2))
    console.print(
        f"computation {t_run:.1f} s, report {t_total - t_run:.1f} s, total {t_total:.1f} s", style="dim"
    )
    console.print(f"Report written to [bold]{report.parent.resolve()}[/bold] (open {report.name})")


def _console():
    from rich.console import Console

    console = Console()
    if not console.is_terminal:
        # Piped or captured output has no width to fit; keep table rows on one line.
        console = Console(width=130)
    return console


def _table(title, caption=None):
    from rich import box
    from rich.table import Table

    return Table(title=title, caption=caption, box=box.SIMPLE_HEAD, pad_edge=False)


def _rich_table(result):
    from ..experiments.report import TABLE_COLUMNS, format_value

    thr = result.settings["threshold_deg"]
    table = _table(
        title=f"Arm extension, humerus loss {result.profile} (seed {result.seed}): elbow angle = pitch difference, truth 0°",
        caption=f"peak after loss: from the first sample received after the gap; recovery: until |error| stays < "
                f"{thr:g}°; jerk: humerus RMS angular jerk (rcvd: received samples only)",
    )
    for i, (_, header, _) in enumerate(TABLE_COLUMNS):
        table.add_column(header, justify="left" if i == 0 else "right", no_wrap=i == 0)
    for row in result.rows:
        table.add_row(*(format_value(row.get(k), f) for k, _, f in TABLE_COLUMNS))
    return table


def _rich_section2(s2):
    from ..experiments.report import SECTION2_COLUMNS, format_value

    table = _table(title=f"Section II analogue: linear pitch sweep, humerus loss {s2.profile} "
                        f"(paper: max 8.5° single frame, 14.9° data fusion)")
    for i, (_, header, _) in enumerate(SECTION2_COLUMNS):
        table.add_column(header, justify="left" if i == 0 else "right", no_wrap=i == 0)
    for row in s2.rows:
        table.add_row(*(format_value(row.get(k), f) for k, _, f in SECTION2_COLUMNS))
    return table


@click.command(context_settings=_CONTEXT)
@click.argument("profile_text", metavar="PROFILE", callback=_profile_option)
@click.option("--packets", type=click.IntRange(min=1), default=10000, show_default=True,
              help="Number of packets to draw.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Seed of random loss models.")
@click.option("--samples-per-packet", type=click.IntRange(min=1), default=6, show_default=True,
              help="Samples carried by one packet.")
def profile(profile_text, packets, seed, samples_per_packet):
    """Measure a loss PROFILE: loss rate and burst-length histogram.

    PROFILE is any loss-profile string, e.g. 'ge:p=0.028,r=0.25',
    'bernoulli:0.05', 'burst:at=80,packets=4'. Bursts are counted in packets.
    """
    from ..loss import inject

    real = inject(packets * samples_per_packet, profile_text, seed=seed, samples_per_packet=samples_per_packet)
    st = real.statistics
    console = _console()
    console.print(f"profile [bold]{real.model.to_string()}[/bold], {st.n_packets} packets "
                  f"({samples_per_packet} samples each), seed {seed}")
    console.print(f"loss rate {st.loss_rate:.4%} ({st.n_lost} packets lost), {st.n_bursts} bursts"
                  + (f", mean burst {st.mean_burst_length:.3g} packets, longest {st.max_burst_length}"
                     if st.n_bursts else ""))
    if not st.n_bursts:
        return
    table = _table("burst-length histogram")
    table.add_column("burst (packets)", justify="right")
    table.add_column("bursts", justify="right")
    table.add_column("share of bursts", justify="right")
    table.add_column("lost packets", justify="right")
    table.add_column("", justify="left")
    top = max(st.bursts.values())
    for length, count in st.bursts.items():
        bar = "█" * max(1, round(16 * count / top))
        table.add_row(str(length), str(count), f"{count / st.n_bursts:.1%}", str(length * count), bar)
    console.print(table)


if __name__ == "__main__":  # pragma: no cover
    main()
