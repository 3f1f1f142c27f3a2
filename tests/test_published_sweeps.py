"""The published sweeps (``docs/sweeps``) are what this code makes: a sample of their
rows, made again from their keys, equal in every column a seed decides. A speed-up (or
any change) that moved a result fails here, and the sweeps must be made again."""

from __future__ import annotations

import csv
import random
from pathlib import Path

import pytest

from wsan_nav.tools.experiments import fig4, fig5
from wsan_nav.tools.sweep import run_trial

SWEEPS = Path(__file__).resolve().parents[1] / "docs" / "sweeps"
#: columns a seed does not decide: the wall clock and the code's commit; fig5's frame
#: counts also hold the lease renewals issue 14 added after those rows were made
UNDECIDED = {"fig4": {"wall_s", "commit"}, "fig5": {"wall_s", "commit", "frames"}}


def _trial(experiment: str, row: dict):
    if experiment == "fig4":
        return fig4.Trial(float(row["density"]), int(row["seed"]), row["series"])
    return fig5.Trial(
        float(row["density"]),
        int(row["seed"]),
        int(row["listeners"]),
        row["beacon"],
        float(row["base_density"]),
        row["stepping"],
    )


def _sample(experiment: str, count: int) -> list[dict]:
    """Rows of the published sweep the scheduler made (a threaded row is not
    reproducible, its row says so), drawn across it."""
    with (SWEEPS / experiment / "results.csv").open(newline="") as file:
        rows = [row for row in csv.DictReader(file) if row.get("reproducible", "True") == "True"]
    return random.Random(experiment).sample(rows, count)


def _cell(value) -> str:
    """As ``csv`` writes it: None as an empty cell."""
    return "" if value is None else str(value)


@pytest.mark.parametrize("experiment", ["fig4", "fig5"])
def test_published_rows_are_made_again_from_their_keys(experiment):
    for row in _sample(experiment, 4):
        trial = _trial(experiment, row)
        assert trial.key == row["key"]
        made = {column: _cell(value) for column, value in run_trial(trial).items()}
        differ = {
            column: (row[column], made[column])
            for column in row
            if column not in UNDECIDED[experiment] and made[column] != row[column]
        }
        assert differ == {}, row["key"]
