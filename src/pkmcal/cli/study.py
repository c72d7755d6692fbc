"""``pkmcal study``: Monte-Carlo accuracy studies (docs/montecarlo.md).

Thin: :mod:`pkmcal.montecarlo` draws, identifies and summarises; this module reads the inputs, starts or
connects to the Dask cluster, shows progress and writes nothing but the study directory.
"""

from __future__ import annotations

import typer

from pkmcal.cli import app

study_app = typer.Typer(
    help="Monte-Carlo accuracy studies on Dask (docs/montecarlo.md).", no_args_is_help=True
)
app.add_typer(study_app, name="study")
