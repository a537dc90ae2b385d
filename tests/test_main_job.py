"""The main job's HTML renders math offline: MathJax is copied beside the pages and loaded from
there, never from the web."""

import re

import nbformat
from nbconvert import HTMLExporter

from vicesbook.experiments.main_job import local_mathjax


def test_exported_html_loads_a_local_mathjax(tmp_path):
    url = local_mathjax(tmp_path)
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_markdown_cell(r"$$M \ddot q + h = \tau$$")])
    html, _ = HTMLExporter(mathjax_url=url).from_notebook_node(nb)
    sources = re.findall(r'<script[^>]+src="([^"]*MathJax[^"]*)"', html)
    assert sources and all(s.startswith("mathjax/MathJax.js") for s in sources)
    assert (tmp_path / "mathjax" / "MathJax.js").stat().st_size > 10_000
    assert (tmp_path / "mathjax" / "config" / "TeX-AMS-MML_HTMLorMML-full.js").exists()
