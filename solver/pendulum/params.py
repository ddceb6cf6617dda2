"""Every parameter of the Wilberforce pendulum model, in one typed place.

All values are SI (metres, kilograms, seconds, pascals). The defaults are the paper's
(Harsch, Capobianco & Eugster, PAMM 2021) as docs/model.md resolves them:
spring steel EN 10270-1, 20 coils of radius 16 mm, wire diameter 1 mm, rise 1 mm per coil,
128 cubic B-spline elements, a steel bob with four screws and four nuts.

A TOML file overrides any subset, section by section::

    [spring]
    coil_radius = 0.016
    [bob]
    eccentricity = 0.00775

>>> p = Parameters()
>>> round(p.spring.wire_length, 3)
2.011
>>> p.with_values(bob={"eccentricity": -0.001})  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
wilberviz.solver.pendulum.params.ParameterError: bob.eccentricity = -0.001 is out of range: ...
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class Bounds:
    """The valid range of one named value, as its validation states it (SI units).

    ``lo``/``hi`` may be None (unbounded); ``lo_open`` says whether ``lo`` itself is excluded (``hi`` is
    always included). ``str()`` is the validation's one-line message; :meth:`for_option` says the same
    range under a command-line option's name and in its units, so that no caller restates the range.

    >>> b = Bounds("bob.eccentricity", 0.031, 0.0029625, 0.0300375, lo_open=False, unit="m", why="on the screw")
    >>> str(b)
    'bob.eccentricity = 0.031 is out of range: must lie in [0.0029625, 0.0300375] m (on the screw)'
    >>> b.for_option("--eccentricity", scale=1e3, unit="mm")
    '--eccentricity 31 mm is out of range: must lie in [2.9625, 30.0375] mm (on the screw)'
    """

    name: str
    value: float
    lo: float | None
    hi: float | None
    lo_open: bool = True
    unit: str = ""
    why: str = ""

    def contains(self, value: float) -> bool:
        lo, hi = self.lo, self.hi
        return (math.isfinite(value) and not (lo is not None and (value <= lo if self.lo_open else value < lo))
                and not (hi is not None and value > hi))

    def range_text(self, scale: float = 1.0, unit: str | None = None) -> str:
        """"must lie in [lo, hi] unit (why)", the bounds times ``scale`` (> 0) in ``unit`` (default: own)."""
        unit = self.unit if unit is None else unit
        lo = None if self.lo is None else self.lo * scale
        hi = None if self.hi is None else self.hi * scale
        if hi is None:
            rng = f"must be {'>' if self.lo_open else '>='} {lo:g}"
        elif lo is None:
            rng = f"must be <= {hi:g}"
        else:
            rng = f"must lie in {'(' if self.lo_open else '['}{lo:g}, {hi:g}]"
        return rng + (f" {unit}" if unit else "") + (f" ({self.why})" if self.why else "")

    def for_option(self, option: str, scale: float = 1.0, unit: str | None = None) -> str:
        """The message for a command-line ``option`` whose value is ``scale`` times this one, in ``unit``."""
        u = self.unit if unit is None else unit
        return f"{option} {self.value * scale:g}{' ' + u if u else ''} is out of range: {self.range_text(scale, unit)}"

    def __str__(self) -> str:
        return f"{self.name} = {self.value:g} is out of range: {self.range_text()}"


class ParameterError(ValueError):
    """A parameter outside its valid range; the message is one line naming it and the range, and
    ``bounds`` (a :class:`Bounds`, or None for errors that are not a range) holds the range itself."""

    def __init__(self, message: str, bounds: Bounds | None = None):
        super().__init__(message)
        self.bounds = bounds


def _check_range(name: str, value: float, lo: float | None, hi: float | None,
                 lo_open: bool = True, unit: str = "", why: str = "") -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise ParameterError(f"{name} = {value!r} must be a finite number")
    b = Bounds(name, value, lo, hi, lo_open, unit, why)
    if not b.contains(value):
        raise ParameterError(str(b), b)


@dataclass(frozen=True)
class Spring:
    """The helical spring: geometry (paper eq. (1) with the rise n*c, docs/model.md#gravity-and-geometry)
    and material (docs/model.md#material-law)."""

    coil_radius: float = 0.016          # R [m]
    wire_diameter: float = 0.001        # d [m]
    coils: float = 20.0                 # n [-]
    pitch: float = 0.001                # c, rise per coil [m]
    density: float = 7850.0             # rho_0 [kg/m^3]
    youngs_modulus: float = 206e9       # E [Pa]
    shear_modulus: float = 81.5e9       # G [Pa]

    def validate(self) -> None:
        _check_range("spring.coil_radius", self.coil_radius, 0.0, None, unit="m")
        _check_range("spring.wire_diameter", self.wire_diameter, 0.0, self.coil_radius, unit="m",
                     why="the wire must be thinner than the coil radius")
        _check_range("spring.coils", self.coils, 0.0, 1000.0)
        _check_range("spring.pitch", self.pitch, 0.0, None, unit="m")
        _check_range("spring.density", self.density, 0.0, None, unit="kg/m^3")
        _check_range("spring.youngs_modulus", self.youngs_modulus, 0.0, None, unit="Pa")
        _check_range("spring.shear_modulus", self.shear_modulus, 0.0, None, unit="Pa")

    @property
    def height(self) -> float:
        """Unloaded height n c of the helix [m] (docs/model.md#gravity-and-geometry)."""
        return self.coils * self.pitch

    @property
    def wire_length(self) -> float:
        """L = sqrt((2 pi R n)^2 + (n c)^2) [m]."""
        return math.hypot(2.0 * math.pi * self.coil_radius * self.coils, self.height)

    @property
    def helix_angle(self) -> float:
        """Pitch angle alpha of the unloaded helix [rad]."""
        return math.atan2(self.pitch, 2.0 * math.pi * self.coil_radius)

    @property
    def area(self) -> float:
        """A = pi d^2 / 4 [m^2]."""
        return math.pi * self.wire_diameter**2 / 4.0

    @property
    def second_moment(self) -> float:
        """I_2 = I_3 = pi d^4 / 64 [m^4]."""
        return math.pi * self.wire_diameter**4 / 64.0

    @property
    def polar_moment(self) -> float:
        """I_p = pi d^4 / 32 [m^4]."""
        return math.pi * self.wire_diameter**4 / 32.0

    @property
    def mass(self) -> float:
        """Mass of the wire [kg]."""
        return self.density * self.area * self.wire_length


@dataclass(frozen=True)
class Discretization:
    """B-spline director beam discretization (paper: 128 cubic uniform elements)."""

    elements: int = 128
    degree: int = 3
    min_elements_per_coil: float = 5.0   # with 4 (80 elements) the load stepping to the full weight stalls at 57 %
    stabilization: float = 1e-2          # share of the axial/shear energy on the full rule (see solver.beam)

    def validate(self, coils: float) -> None:
        if not isinstance(self.degree, int) or isinstance(self.degree, bool) or not 2 <= self.degree <= 5:
            raise ParameterError(f"discretization.degree = {self.degree!r} is out of range: "
                                 "must be an integer in [2, 5]")
        if not (isinstance(self.stabilization, (int, float)) and 0.0 <= self.stabilization <= 0.1):
            raise ParameterError(f"discretization.stabilization = {self.stabilization!r} is out of range: "
                                 "must lie in [0, 0.1]")
        lo = max(1, math.ceil(self.min_elements_per_coil * coils))
        if not isinstance(self.elements, int) or isinstance(self.elements, bool) or not lo <= self.elements <= 4096:
            raise ParameterError(
                f"discretization.elements = {self.elements!r} is out of range: must be an integer in "
                f"[{lo}, 4096] (at least {self.min_elements_per_coil:g} elements per coil for {coils:g} coils)")


@dataclass(frozen=True)
class Bob:
    """The bob (docs/model.md#bob-geometry-and-nuts): steel cylinder, four radial screws in its
    mid-plane, a nut on each.

    ``eccentricity`` e places each nut's centre at radius ``cylinder_radius + e``.
    """

    density: float = 7850.0             # [kg/m^3]
    cylinder_radius: float = 0.018      # [m]
    cylinder_height: float = 0.050      # [m]
    screw_diameter: float = 0.005       # [m]
    screw_length: float = 0.033         # [m], from the mantle outwards
    nut_outer_diameter: float = 0.019   # [m]
    nut_bore: float = 0.005             # [m]
    nut_thickness: float = 0.005925     # [m]
    eccentricity: float = 0.00775       # e [m]; reproduces the paper's inertia

    @property
    def eccentricity_range(self) -> tuple[float, float]:
        """The e for which the whole nut sits on its screw [m]."""
        half = self.nut_thickness / 2.0
        return half, self.screw_length - half

    def validate(self) -> None:
        for name in ("density", "cylinder_radius", "cylinder_height", "screw_diameter", "screw_length",
                     "nut_outer_diameter", "nut_thickness"):
            _check_range(f"bob.{name}", getattr(self, name), 0.0, None,
                         unit="kg/m^3" if name == "density" else "m")
        _check_range("bob.screw_diameter", self.screw_diameter, 0.0, self.cylinder_height, unit="m",
                     why="the screw must fit in the cylinder's height")
        _check_range("bob.nut_bore", self.nut_bore, self.screw_diameter, self.nut_outer_diameter,
                     lo_open=False, unit="m", why="the bore must fit over the screw and inside the nut")
        _check_range("bob.nut_thickness", self.nut_thickness, 0.0, self.screw_length, unit="m",
                     why="the nut must be shorter than its screw")
        lo, hi = self.eccentricity_range
        _check_range("bob.eccentricity", self.eccentricity, lo, hi, lo_open=False, unit="m",
                     why="the nut must stay on its screw")


@dataclass(frozen=True)
class Environment:
    gravity: float = 9.81               # g [m/s^2], acting along -e3 (docs/model.md#gravity-and-geometry)

    def validate(self) -> None:
        _check_range("environment.gravity", self.gravity, 0.0, 1000.0, lo_open=False, unit="m/s^2")


@dataclass(frozen=True)
class Parameters:
    """The whole model. ``Parameters()`` is the paper's pendulum."""

    spring: Spring = field(default_factory=Spring)
    discretization: Discretization = field(default_factory=Discretization)
    bob: Bob = field(default_factory=Bob)
    environment: Environment = field(default_factory=Environment)

    def __post_init__(self) -> None:
        self.spring.validate()
        self.discretization.validate(self.spring.coils)
        self.bob.validate()
        self.environment.validate()

    def with_values(self, **sections: dict[str, Any]) -> Parameters:
        """A copy with some fields replaced, validated: ``p.with_values(bob={"eccentricity": 0.01})``."""
        kw = {}
        for sec_name, values in sections.items():
            if sec_name not in _SECTIONS:
                raise ParameterError(f"unknown section [{sec_name}]: valid sections are {', '.join(_SECTIONS)}")
            sec = getattr(self, sec_name)
            valid = {f.name: f.type for f in fields(sec)}
            for key, val in values.items():
                if key not in valid:
                    raise ParameterError(f"unknown parameter {sec_name}.{key}: valid are {', '.join(valid)}")
                if valid[key] == "int" and not (isinstance(val, int) and not isinstance(val, bool)):
                    raise ParameterError(f"{sec_name}.{key} = {val!r} must be an integer")
                if valid[key] == "float" and isinstance(val, int) and not isinstance(val, bool):
                    values = {**values, key: float(val)}
            kw[sec_name] = replace(sec, **values)
        return replace(self, **kw)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return {name: asdict(getattr(self, name)) for name in _SECTIONS}


_SECTIONS = ("spring", "discretization", "bob", "environment")


def read_toml(path: str | Path, what: str = "config file") -> dict:
    """The TOML table of ``path``, or a one-line ParameterError naming ``what`` and the problem."""
    where = f"{what} {str(path)!r}"
    try:
        return tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ParameterError(f"{where} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ParameterError(f"{where} cannot be read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{where} is not valid TOML: {exc}") from None


def load_parameters(path: str | Path | None = None, **overrides: dict[str, Any]) -> Parameters:
    """The paper's parameters, overridden by a TOML file (if given), then by ``overrides``."""
    params = Parameters()
    if path is not None:
        data = read_toml(path)
        for key, val in data.items():
            if not isinstance(val, dict):
                raise ParameterError(f"config file {str(path)!r}: top-level key {key!r} must be a [section]; "
                                     f"valid sections are {', '.join(_SECTIONS)}")
        params = params.with_values(**data)
    overrides = {k: v for k, v in overrides.items() if v}
    if overrides:
        params = params.with_values(**overrides)
    return params
