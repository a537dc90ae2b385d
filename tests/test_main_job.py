"""The main job's HTML renders math offline: MathJax is copied beside the pages and loaded from
there, never from the web."""

import os
import re

import nbformat
from nbconvert import HTMLExporter

from vicesbook.experiments.render_notebooks import local_mathjax


def test_exported_html_loads_a_local_mathjax(tmp_path):
    url = local_mathjax(tmp_path)
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_markdown_cell(r"$$M \ddot q + h = \tau$$")])
    html, _ = HTMLExporter(mathjax_url=url).from_notebook_node(nb)
    sources = re.findall(r'<script[^>]+src="([^"]*MathJax[^"]*)"', html)
    assert sources and all(s.startswith("mathjax/MathJax.js") for s in sources)
    assert (tmp_path / "mathjax" / "MathJax.js").stat().st_size > 10_000
    assert (tmp_path / "mathjax" / "config" / "TeX-AMS-MML_HTMLorMML-full.js").exists()


def test_the_main_job_shows_each_notebooks_progress_and_the_live_bar(tmp_path, capsys,
                                                                     monkeypatch):
    """Each notebook gets a bar of its code cells; a tqdm bar that a cell draws shows in it;
    the HTML and the timings the next run quotes are written; the mode reaches the kernel."""
    from vicesbook.experiments.render_notebooks import run_notebooks

    for key in ("VICESBOOK_MODE", "VICESBOOK_QUICK"):  # run_notebooks sets them: restore after
        monkeypatch.setenv(key, os.environ.get(key, ""))
    v4 = nbformat.v4
    cells = [v4.new_markdown_cell("# a"), v4.new_code_cell(
        "import os\nfrom tqdm import tqdm\nfor _ in tqdm(range(3), unit='step', desc='live'):\n"
        "    pass\nassert os.environ['VICESBOOK_MODE'] == 'quick'")]
    for name in ("01_a", "02_b"):
        nbformat.write(v4.new_notebook(cells=cells), tmp_path / f"{name}.ipynb")
    out = tmp_path / "out"
    written = run_notebooks(out, mode="quick", folder=tmp_path)
    assert [p.name for p in written] == ["01_a.html", "02_b.html"]
    err = capsys.readouterr().err.replace("\r", "\n")
    assert "1/2 01_a" in err and "2/2 02_b" in err and "1/1 [" in err  # one code cell each
    assert "live: 100%" in err and "3/3" in err  # the cell's own bar, in the postfix
    import json
    timings = json.loads((out / "timings.json").read_text())
    assert set(timings["quick"]) == {"01_a", "02_b"}
    run_notebooks(out, mode="quick", folder=tmp_path)
    assert "as last time" in capsys.readouterr().out  # the second run quotes the first's time


def test_the_notebook_mode_comes_from_the_environment_and_a_bad_one_is_named(monkeypatch):
    from vicesbook import notebook_mode

    monkeypatch.delenv("VICESBOOK_MODE", raising=False)
    monkeypatch.setenv("VICESBOOK_QUICK", "1")
    assert notebook_mode() == "quick"  # CI's switch
    monkeypatch.setenv("VICESBOOK_QUICK", "0")
    assert notebook_mode() == "default"
    monkeypatch.setenv("VICESBOOK_MODE", "Full")
    assert notebook_mode() == "full"
    monkeypatch.setenv("VICESBOOK_MODE", "fast")
    import pytest
    with pytest.raises(ValueError, match="'fast' is not a mode; choose one of quick, default, full"):
        notebook_mode()
