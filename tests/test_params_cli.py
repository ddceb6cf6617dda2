"""Parameters, config files and the command line's handling of bad input."""

import json
import subprocess
import sys

import pytest

from wilberviz.solver.pendulum.params import ParameterError, Parameters, load_parameters


def run(*args):
    return subprocess.run([sys.executable, "-m", "wilberviz.cli", *args], capture_output=True, text=True, timeout=300)


def test_defaults_are_the_papers():
    p = Parameters()
    assert (p.spring.coils, p.spring.coil_radius, p.spring.wire_diameter) == (20, 0.016, 0.001)
    assert p.discretization.elements == 128
    assert p.environment.gravity == 9.81


def test_toml_overrides_and_validation(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text("[spring]\ncoils = 10\n[bob]\neccentricity = 0.012\n")
    p = load_parameters(f)
    assert p.spring.coils == 10 and p.bob.eccentricity == 0.012 and p.spring.coil_radius == 0.016
    for text, name in (("[spring]\ncoil_radius = -0.01\n", "spring.coil_radius"),
                       ("[bob]\neccentricity = 0.04\n", "bob.eccentricity"),
                       ("[spring]\nradius = 1\n", "spring.radius"),
                       ("[discretization]\nelements = 10\n", "discretization.elements"),
                       ("[spring\n", "not valid TOML")):
        f.write_text(text)
        with pytest.raises(ParameterError, match=name.replace(".", r"\.")):
            load_parameters(f)


@pytest.mark.parametrize("args, names", [
    (["--eccentricity", "-3"], ["--eccentricity", "[2.9625, 30.0375] mm"]),
    (["--eccentricity", "31"], ["--eccentricity", "[2.9625, 30.0375] mm"]),
    (["--elements", "0"], ["--elements", "[100, 4096]"]),
])
def test_bad_command_line_input_is_one_line_with_exit_code_2(args, names):
    r = run("info", *args)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr
    for n in names:
        assert n in lines[0]


def test_bad_config_file_is_one_line_with_exit_code_2(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[spring]\ncoil_radius = -0.01\n")
    r = run("info", "--config", str(f))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "spring.coil_radius" in r.stderr and "> 0" in r.stderr
    r = run("info", "--config", str(tmp_path / "missing.toml"))
    assert r.returncode == 2 and "does not exist" in r.stderr


@pytest.mark.slow
def test_info_json_has_the_model_card_keys():
    r = run("info", "--json")
    assert r.returncode == 0, r.stderr
    card = json.loads(r.stdout)
    assert set(card) == {"unknowns_q", "unknowns_lambda", "bob_mass_kg", "bob_inertia_kgm2", "eccentricity_mm",
                         "static_stretch_m", "static_twist_rad", "axial_stiffness_N_per_m",
                         "torsional_stiffness_Nm_per_rad", "coupling_N", "vertical_frequency_hz",
                         "torsional_frequency_hz", "tuning_inertia_kgm2", "tuning_eccentricity_mm", "seconds"}
    assert card["unknowns_q"] == 12 * 131 + 6 and card["unknowns_lambda"] == 6 * 131 + 12
    assert card["eccentricity_mm"] == 7.75
    # internal consistency of the derived figures
    import math
    assert math.isclose(card["vertical_frequency_hz"],
                        math.sqrt(card["axial_stiffness_N_per_m"] / card["bob_mass_kg"]) / (2 * math.pi), rel_tol=1e-12)
    assert math.isclose(card["tuning_inertia_kgm2"], card["torsional_stiffness_Nm_per_rad"] * card["bob_mass_kg"]
                        / card["axial_stiffness_N_per_m"], rel_tol=1e-12)
