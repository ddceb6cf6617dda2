"""``wilberviz sweep``: the two bounce/twist frequencies against the nut eccentricity (the avoided
crossing), from the FE linearization and the lumped model, as CSV and PNG."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .plots import pyplot

PLOTS = "wilberviz sweep plots"     # what needs matplotlib (wilberviz.plots)


def parse_range(text: str, lo_mm: float, hi_mm: float) -> np.ndarray:
    """``start:stop:step`` in mm (stop included) -> eccentricities [m]; ValueError with a one-line reason.

    >>> parse_range("5:6:0.5", 2.96, 30.04) * 1e3
    array([5. , 5.5, 6. ])
    """
    parts = text.split(":")
    if len(parts) != 3:
        raise ValueError(f"--eccentricity {text!r}: expected START:STOP:STEP in mm, e.g. 5:25:0.5")
    try:
        a, b, s = (float(x) for x in parts)
    except ValueError:
        raise ValueError(f"--eccentricity {text!r}: START, STOP and STEP must be numbers (mm)") from None
    if not s > 0:
        raise ValueError(f"--eccentricity {text!r}: the step {s:g} mm must be > 0")
    if not b > a:
        raise ValueError(f"--eccentricity {text!r}: the range is empty or reversed "
                         f"(STOP {b:g} must exceed START {a:g})")
    for v in (a, b):
        if not (lo_mm - 1e-9 <= v <= hi_mm + 1e-9):
            raise ValueError(f"--eccentricity {text!r}: {v:g} mm is off the screw: values must lie in "
                             f"[{lo_mm:g}, {hi_mm:g}] mm")
    n = int(np.floor((b - a) / s + 1e-9))
    if n > 2000:
        raise ValueError(f"--eccentricity {text!r}: {n + 1} values; at most 2001")
    return (a + s * np.arange(n + 1)) * 1e-3


def write(rows: list[dict], out: Path, e_marks: dict | None = None) -> tuple[Path, Path]:
    out.mkdir(parents=True, exist_ok=True)
    csv_path, png_path = out / "sweep.csv", out / "sweep.png"
    with open(csv_path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    plt = pyplot(PLOTS)

    e = np.array([r["eccentricity_mm"] for r in rows])
    col = lambda k: np.array([r[k] for r in rows])  # noqa: E731
    fig, ax = plt.subplots(figsize=(10, 6.5))
    ax.plot(e, col("fe_lower_hz"), "o", color="#1f77b4", ms=4, label="FE linearization, lower mode")
    ax.plot(e, col("fe_upper_hz"), "o", color="#d62728", ms=4, label="FE linearization, upper mode")
    ax.plot(e, col("lumped_lower_hz"), "-", color="#1f77b4", lw=1.5, label="lumped 2-DOF model")
    ax.plot(e, col("lumped_upper_hz"), "-", color="#d62728", lw=1.5)
    ax.plot(e, col("lumped_uncoupled_bounce_hz"), "--", color="0.5", lw=1, label="uncoupled: bounce, twist")
    ax.plot(e, col("lumped_uncoupled_twist_hz"), "--", color="0.5", lw=1)
    for label, x in (e_marks or {}).items():
        ax.axvline(x, color="k", lw=0.8, ls=":")
        ax.text(x, ax.get_ylim()[1], f" {label}", va="top", rotation=90, fontsize=10)
    ax.set_xlabel("nut eccentricity e [mm]")
    ax.set_ylabel("frequency [Hz]")
    ax.set_title("Bounce-twist normal modes of the Wilberforce pendulum: the avoided crossing")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left")
    fig.tight_layout()
    fig.savefig(png_path, dpi=110)
    plt.close(fig)
    return csv_path, png_path
