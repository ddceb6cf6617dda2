import os

import pytest

# every test solves what it checks: the disk cache of static solutions (wilberviz.solver.pendulum.cache) is off, also
# for the commands the tests start (tests/test_cache.py tests the cache itself)
os.environ["WILBERVIZ_CACHE_DIR"] = "off"

from wilberviz.solver.pendulum.params import Parameters
from wilberviz.solver.pendulum.model import model_card


@pytest.fixture(scope="session")
def paper_card():
    """The default (paper's) model: its card, the model and its loaded equilibrium, computed once."""
    return model_card(Parameters())
