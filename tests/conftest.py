"""Shared fixtures: where the TEDS data lives, and the rule for when it is missing.

The real TEDS experiment and simulated runs are read in place from ``../shared/data/teds`` (beside
the repository checkout; see that folder's README for their public source). Outside CI a test that
needs them is skipped with that message; in CI (``CI=true``) their absence is a failure.
"""

from __future__ import annotations

import os

# One BLAS thread per test process, set before numpy and scipy load OpenBLAS (a user's own setting
# wins): pytest-xdist already runs a process per core, and OpenBLAS's threads on top of them spin
# against each other on the small matrices the tests use (scipy's expm of a 7x7 in identification),
# which multiplied the CPU of those tests several times on a loaded machine (CHANGELOG).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from pathlib import Path  # noqa: E402

import matplotlib  # noqa: E402
import pytest  # noqa: E402

matplotlib.use("Agg")

REPO = Path(__file__).resolve().parents[1]
TEDS_DIR = REPO.parent / "shared" / "data" / "teds"
EXPERIMENT_CSV = TEDS_DIR / "experiment_ghx_formatted.csv"


def require_teds() -> Path:
    """Return the TEDS data folder, or skip (fail in CI) when it is not there."""
    if EXPERIMENT_CSV.is_file():
        return TEDS_DIR
    msg = (f"TEDS data not found at {TEDS_DIR}: these tests read the real experiment from ../shared/data/teds "
           "beside the checkout (source: aims-umich/TEDS_DT_AL, see shared/data/teds/README.md)")
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(msg)
    pytest.skip(msg)


@pytest.fixture(scope="session")
def teds_dir() -> Path:
    """The folder with the real TEDS experiment and the simulated runs."""
    return require_teds()


@pytest.fixture(scope="session")
def teds_reference():
    """Savitzky–Golay reference of the real TEDS experiment (spec section 3)."""
    require_teds()
    from adaptive_ies.models.data import load_teds_csv

    return load_teds_csv(EXPERIMENT_CSV).reference()
