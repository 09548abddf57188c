"""Command-line interface: ``wsnmocap``, one module per group of subcommands.

The modules only parse options, print and time; the work is in the library.
"""

from __future__ import annotations

import click

from .. import __version__
from ._common import CONTEXT as _CONTEXT
from .biomech import calibrate_command, export_command
from .data import data
from .demo import demo, profile
from .evaluate import eval_command, sweep_command
from .realtime import emulate_command, serve_command, warmup_command
from .view import view_command

__all__ = ["main"]


@click.group(context_settings=_CONTEXT)
@click.version_option(__version__, "-V", "--version", prog_name="wsnmocap")
def main():
    """wsnmocap: IMU motion tracking over lossy wireless sensor networks.

    Orientation estimation that recovers from packet loss (De Vito et al.'s
    SLERP hybrid of a fusion filter and a single-frame estimator, and its
    alternatives), a two-segment arm simulator with the paper's sensor models,
    and seeded packet-loss models.
    """


main.add_command(demo)
main.add_command(profile)
main.add_command(data)
main.add_command(eval_command)
main.add_command(sweep_command)
main.add_command(emulate_command)
main.add_command(serve_command)
main.add_command(warmup_command)
main.add_command(view_command)
main.add_command(calibrate_command)
main.add_command(export_command)
