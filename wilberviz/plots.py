"""matplotlib, the optional ``plots`` extra: the core and the app run without it; the commands that draw
figures (``paper``, ``sweep``, ``fit --out``, ``study``'s map) check for it before any work.

>>> plt = pyplot("paper")            # matplotlib.pyplot on the Agg backend (files, no display)
>>> plt.get_backend().lower()
'agg'
"""

from __future__ import annotations

INSTALL = 'pip install "wilberviz[plots]"'


class PlotsMissing(RuntimeError):
    """matplotlib is not installed; the message says in one line what needs it and how to install it."""


def pyplot(what: str):
    """``matplotlib.pyplot`` with the file backend Agg, or :class:`PlotsMissing` naming ``what`` needs it
    (e.g. ``"wilberviz paper draws its figure"``)."""
    try:
        import matplotlib
    except ModuleNotFoundError as exc:
        if exc.name != "matplotlib":
            raise
        raise PlotsMissing(f"{what} with matplotlib: {INSTALL}") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
