"""``wsnmocap data``: data sets (``wsnmocap data fetch broad``).

Thin by design: the work is in :mod:`wsnmocap.io.fetch`.
"""

from __future__ import annotations

from pathlib import Path

import click

from ._common import CONTEXT as _CONTEXT

__all__ = ["data"]


@click.group(context_settings=_CONTEXT)
def data():
    """Data sets: download and check them."""


@data.group(context_settings=_CONTEXT)
def fetch():
    """Download a data set, verified against registered SHA-256 checksums."""


@fetch.command("broad", context_settings=_CONTEXT)
@click.option("--dest", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Folder to download into (and the cache: files already there with the right checksum are "
                   "not downloaded again) [default: $WSNMOCAP_CACHE/broad or the OS user cache].")
@click.option("--base-url", default=None, metavar="URL",
              help="Raw-file root of the BROAD repository or of a mirror with its layout "
                   "[default: https://raw.githubusercontent.com/dlaidig/broad/main/].")
@click.option("--flat", is_flag=True, help="The mirror at --base-url holds all files in one folder under their local names.")
@click.option("--trial", "trials", multiple=True, metavar="NAME",
              help="Fetch only this trial or file (repeatable), e.g. 02_undisturbed_slow_rotation_B.")
@click.option("--timeout", type=click.FloatRange(min=0, min_open=True), default=60.0, show_default=True,
              help="Network timeout per request, s.")
def broad(dest, base_url, flat, trials, timeout):
    """Fetch wsnmocap's eleven BROAD trials plus trials.json and the reference results.

    BROAD: Laidig, Caruso, Cereatti, Seel, "BROAD - A Benchmark for Robust
    Inertial Orientation Estimation", Data 6(7):72, 2021, licensed CC BY 4.0
    (attribution required when results or copies are published). Only the
    eleven trials wsnmocap evaluates on are registered.
    """
    from ..io.fetch import broad_file_names, fetch_broad

    try:
        names = broad_file_names(trials or None)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--trial") from None

    def report(name, status):
        click.echo(f"  {status:10s} {name}")

    try:
        result = fetch_broad(dest, base_url, files=names, flat=flat, timeout=timeout, progress=report)
    except (ValueError, OSError) as exc:
        raise click.ClickException(str(exc)) from None
    click.echo(
        f"{len(result.files)} file(s) in {result.directory} "
        f"({len(result.downloaded)} downloaded, {len(result.cached)} already there, all checksums verified)"
    )
    click.echo(f"Use them with: export WSNMOCAP_BROAD={result.directory}")
