"""Command-line options that several commands share (typer.Option objects may serve many commands)."""

import typer

ConfigOpt = typer.Option(None, "--config", help="TOML file overriding the paper's parameters (SI units).")
ElemOpt = typer.Option(None, "--elements", help="Number of B-spline elements (default 128).")
