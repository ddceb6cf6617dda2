"""The ``wilberviz`` command line."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer

from solver.params import ParameterError, Parameters, load_parameters

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Nonlinear director-beam simulation of the Wilberforce pendulum.")


@app.callback()
def _root() -> None:
    """Nonlinear director-beam simulation of the Wilberforce pendulum."""


def fail(message: str) -> None:
    """One line on stderr, exit code 2."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(2)


def build_parameters(config: Optional[Path], eccentricity_mm: Optional[float], elements: Optional[int]) -> Parameters:
    """The config file's (or the paper's) parameters with the command-line overrides, validated."""
    try:
        params = load_parameters(config)
        if eccentricity_mm is not None:
            lo, hi = params.bob.eccentricity_range
            if not (lo * 1e3 - 1e-9 <= eccentricity_mm <= hi * 1e3 + 1e-9):
                fail(f"--eccentricity {eccentricity_mm:g} mm is out of range: must lie in "
                     f"[{lo * 1e3:g}, {hi * 1e3:g}] mm (the nut must stay on its screw)")
            params = params.with_values(bob={"eccentricity": eccentricity_mm * 1e-3})
        if elements is not None:
            try:
                params = params.with_values(discretization={"elements": elements})
            except ParameterError as exc:
                fail(f"--elements: {exc}")
    except ParameterError as exc:
        fail(str(exc))
    return params


ConfigOpt = typer.Option(None, "--config", help="TOML file overriding the paper's parameters (SI units).")
EccOpt = typer.Option(None, "--eccentricity", help="Nut eccentricity e [mm] (default: the paper's inertia, 7.75).")
ElemOpt = typer.Option(None, "--elements", help="Number of B-spline elements (default 128).")


@app.command()
def info(
    eccentricity: Optional[float] = EccOpt,
    elements: Optional[int] = ElemOpt,
    config: Optional[Path] = ConfigOpt,
    as_json: bool = typer.Option(False, "--json", help="Print the model card as JSON (SI units)."),
) -> None:
    """Print the model card: sizes, bob, static equilibrium, tangent stiffnesses, tuning."""
    params = build_parameters(config, eccentricity, elements)
    from solver.pendulum import model_card
    from solver.statics import ConvergenceError

    try:
        card, _, _ = model_card(params)
    except ConvergenceError as exc:
        fail(f"static equilibrium failed: {exc}")
    if as_json:
        typer.echo(json.dumps(card.to_json(), indent=2))
        return
    e_t = card.tuning_eccentricity_mm
    I = card.bob_inertia_kgm2
    lines = [
        "wilberviz model card",
        f"  spring        {params.spring.coils:g} coils, R = {params.spring.coil_radius * 1e3:g} mm, "
        f"d = {params.spring.wire_diameter * 1e3:g} mm, wire length {card.wire_length_m:.4f} m, "
        f"wire mass {card.wire_mass_kg * 1e3:.2f} g",
        f"  beam          {params.discretization.elements} B-spline elements of degree {params.discretization.degree}: "
        f"{card.unknowns_q} coordinates q, {card.unknowns_lambda} multipliers lambda",
        f"  helix fit     centreline error {card.fit.centreline_error * 1e6:.2f} um (wire radius "
        f"{params.spring.wire_diameter * 5e5:.0f} um), director error {card.fit.director_error:.2e}",
        f"  bob           m = {card.bob_mass_kg:.4f} kg, Theta = diag({I[0]:.4e}, {I[1]:.4e}, {I[2]:.4e}) kg m^2 "
        f"at e = {card.eccentricity_mm:g} mm",
        f"  equilibrium   stretch {card.static_stretch_m * 1e3:.2f} mm, twist {card.static_twist_rad:.4f} rad "
        f"({card.load_steps} load steps, {card.newton_iterations} Newton iterations; residuals "
        f"{card.equilibrium_residual_N:.1e} N, |g| {card.constraint_residual:.1e})",
        f"  stiffness     k = {card.axial_stiffness_N_per_m:.4f} N/m, delta = {card.torsional_stiffness_Nm_per_rad:.4e} N m/rad, "
        f"coupling = {card.coupling_N:.4e} N",
        f"  frequencies   vertical {card.vertical_frequency_hz:.4f} Hz, torsional {card.torsional_frequency_hz:.4f} Hz",
        f"  tuning        I_zz = delta m / k = {card.tuning_inertia_kgm2:.4e} kg m^2 -> "
        + (f"e = {e_t:.3f} mm" if e_t is not None else "no eccentricity on the screw reaches it"),
        f"  computed in   {card.seconds:.2f} s",
    ]
    typer.echo("\n".join(lines))


def main() -> None:
    app()


if __name__ == "__main__":
    main()
