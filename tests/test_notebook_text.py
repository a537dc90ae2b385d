"""The notebooks state what was found: no wording of a campaign still in progress (tranche 1 is
complete), and the series opens with 00 and closes with 07."""

import re
from pathlib import Path

import nbformat
import pytest

NOTEBOOKS = sorted((Path(__file__).parents[1] / "notebooks").glob("[0-9][0-9]_*.ipynb"))
STALE = ("still training", "so far", "fill in", "fills in", "grow as", "until the campaign",
         "accumulates runs", "as runs are evaluated", "before the evaluations arrive",
         "provisional", "runs in progress", "still running")


def test_the_series_has_a_start_and_a_findings_notebook():
    names = [p.name for p in NOTEBOOKS]
    assert names[0] == "00_start_here.ipynb" and names[-1] == "07_findings.ipynb"
    assert len(names) == 8


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_no_notebook_reads_as_if_tranche_1_were_in_progress(path):
    nb = nbformat.read(path, as_version=4)
    found = [(i, phrase) for i, cell in enumerate(nb.cells)
             for phrase in STALE if re.search(re.escape(phrase), cell.source, re.IGNORECASE)]
    assert not found, f"{path.name}: in-progress wording {found}"
