import os

import pytest

# every test solves what it checks: the disk cache of static solutions (wilberviz.solver.pendulum.cache) is off, also
# for the commands the tests start (tests/test_cache.py tests the cache itself)
os.environ["WILBERVIZ_CACHE_DIR"] = "off"

from wilberviz.solver.pendulum.model_card import model_card
from wilberviz.solver.pendulum.params import Parameters

# the quick loop (plain `pytest`) leaves out the long physics runs and the browser; `--full` runs all
FULL_ONLY = ("slow", "browser")


def pytest_addoption(parser):
    parser.addoption("--full", action="store_true", default=False,
                     help="run the whole suite, also the tests marked slow or browser (the quick loop skips them)")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--full"):
        return
    for item in items:
        marks = [m for m in FULL_ONLY if item.get_closest_marker(m)]
        if marks:
            item.add_marker(pytest.mark.skip(reason=f"marked {' and '.join(marks)}: runs with --full"))


@pytest.fixture(scope="session")
def paper_card():
    """The default (paper's) model: its card, the model and its loaded equilibrium, computed once."""
    return model_card(Parameters())
