"""The model card: what ``wilberviz info`` reports of a pendulum - sizes, bob, static state, tangent
stiffnesses and the tuning (docs/model.md). ``ModelCard.to_json`` is the stable JSON contract
(``JSON_KEYS``); the other fields are for the human-readable card.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..parts.fit_report import FitReport
from .cache import Cache
from .params import Parameters

if TYPE_CHECKING:             # the model's modules (numba, scipy) are imported when a card is computed
    from ..solvers.statics import StaticState
    from .model import Pendulum


@dataclass
class ModelCard:
    unknowns_q: int
    unknowns_lambda: int
    bob_mass_kg: float
    bob_inertia_kgm2: list
    eccentricity_mm: float
    static_stretch_m: float
    static_twist_rad: float
    axial_stiffness_N_per_m: float
    torsional_stiffness_Nm_per_rad: float
    coupling_N: float
    vertical_frequency_hz: float
    torsional_frequency_hz: float
    tuning_inertia_kgm2: float
    tuning_eccentricity_mm: float | None
    seconds: float
    # further figures for the human-readable card (not part of the JSON contract)
    fit: FitReport | None = None
    wire_length_m: float = 0.0
    wire_mass_kg: float = 0.0
    equilibrium_residual_N: float = 0.0
    constraint_residual: float = 0.0
    load_steps: int = 0
    newton_iterations: int = 0
    coupling_asymmetry: float = 0.0
    from_cache: bool = False

    JSON_KEYS = ("unknowns_q", "unknowns_lambda", "bob_mass_kg", "bob_inertia_kgm2", "eccentricity_mm",
                 "static_stretch_m", "static_twist_rad", "axial_stiffness_N_per_m",
                 "torsional_stiffness_Nm_per_rad", "coupling_N", "vertical_frequency_hz",
                 "torsional_frequency_hz", "tuning_inertia_kgm2", "tuning_eccentricity_mm", "seconds")

    def to_json(self) -> dict:
        return {k: getattr(self, k) for k in self.JSON_KEYS}


def cached_card(params: Parameters | None = None, cache: Cache | None = None) -> ModelCard:
    """The model card of ``params`` from the disk cache (:mod:`.cache`, keyed by all the parameters
    and the physics' source), else :func:`model_card` and saved there: ``wilberviz info`` without
    building the model when nothing changed (then ``from_cache``; ``seconds`` stays the time the card
    took to compute)."""
    params = params or Parameters()
    cache = Cache.default() if cache is None else cache
    key = ("card", params)
    hit = cache.load("card", key)
    if hit is not None:
        try:
            fields = json.loads(str(hit["card"]))
            fields["fit"] = FitReport(**fields["fit"])
            card = ModelCard(**fields, from_cache=True)
        except (KeyError, TypeError, ValueError):
            card = None
        if card is not None:
            return card
    card, _, _ = model_card(params)
    fields = dataclasses.asdict(card)
    del fields["from_cache"]
    cache.save("card", key, card=np.array(json.dumps(fields)))
    return card


def model_card(params: Parameters | None = None) -> tuple[ModelCard, Pendulum, StaticState]:
    """Everything ``wilberviz info`` reports: sizes, bob, static state, tangent stiffnesses, tuning."""
    from .model import ALPHA, Pendulum, Z, tuning

    t0 = time.perf_counter()
    model = Pendulum(params)
    p = model.params
    eq = model.static_equilibrium()
    qb0, qb = model.bob_coordinates(model.system.q0), model.bob_coordinates(eq.q)
    tune = tuning(model, eq)
    k, delta, coupling = tune.k, tune.delta, tune.coupling
    m = model.mass_properties.mass
    I_zz = model.mass_properties.Theta[2, 2]
    I_tune, e_tune = tune.inertia_zz, tune.eccentricity
    card = ModelCard(
        unknowns_q=model.system.nq, unknowns_lambda=model.system.nla,
        bob_mass_kg=m, bob_inertia_kgm2=model.mass_properties.principal_moments,
        eccentricity_mm=p.bob.eccentricity * 1e3,
        static_stretch_m=float(qb0[Z] - qb[Z]), static_twist_rad=float(qb[ALPHA] - qb0[ALPHA]),
        axial_stiffness_N_per_m=float(k), torsional_stiffness_Nm_per_rad=float(delta), coupling_N=float(coupling),
        vertical_frequency_hz=math.sqrt(k / m) / (2 * math.pi),
        torsional_frequency_hz=math.sqrt(delta / I_zz) / (2 * math.pi),
        tuning_inertia_kgm2=float(I_tune), tuning_eccentricity_mm=None if e_tune is None else e_tune * 1e3,
        seconds=0.0, fit=model.fit, wire_length_m=p.spring.wire_length, wire_mass_kg=model.beam.mass,
        equilibrium_residual_N=eq.force_residual, constraint_residual=eq.constraint_residual,
        load_steps=eq.load_steps, newton_iterations=eq.iterations,
        coupling_asymmetry=tune.coupling_asymmetry,
    )
    card.seconds = time.perf_counter() - t0
    return card, model, eq
