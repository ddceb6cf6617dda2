"""Command-line options that several commands share (typer.Option objects may serve many commands)."""

import typer

ConfigOpt = typer.Option(None, "--config", help="TOML file overriding the paper's parameters (SI units).")
ElemOpt = typer.Option(None, "--elements", help="Number of B-spline elements (default 128).")
SchedulerOpt = typer.Option(None, "--scheduler",
                            help="tcp://HOST:PORT of a running dask scheduler (default: a local cluster).")
WorkersOpt = typer.Option(None, "--workers", help="Workers of the local cluster (default: one per core).")
