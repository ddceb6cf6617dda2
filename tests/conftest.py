import pytest

from solver.params import Parameters
from solver.pendulum import model_card


@pytest.fixture(scope="session")
def paper_card():
    """The default (paper's) model: its card, the model and its loaded equilibrium, computed once."""
    return model_card(Parameters())
