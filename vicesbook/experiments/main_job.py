"""The main job: execute the notebook series headless and write it as HTML with outputs.

    python -m vicesbook.experiments.main_job [--out out/notebooks] [--quick]

Each ``notebooks/NN_*.ipynb`` runs top to bottom in a fresh kernel (MUJOCO_GL=egl); the executed
notebook is saved as HTML (plots and videos embedded) under ``--out``. ``--quick`` sets
``VICESBOOK_QUICK=1``, the same switch the CI's nbval run uses to shrink long computations.

The math renders offline: a local copy of MathJax 2.7 (from the ``jupyter-server-mathjax``
package) is copied next to the HTML files (``--out``/mathjax) and the pages load it from there.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def local_mathjax(out: Path) -> str:
    """Copy MathJax (jupyter-server-mathjax's static files) to ``out/mathjax``; returns the URL,
    relative to the HTML files, that the exported pages load it from."""
    import jupyter_server_mathjax

    source = Path(jupyter_server_mathjax.__file__).parent / "static"
    target = out / "mathjax"
    if not (target / "MathJax.js").exists():
        shutil.copytree(source, target, dirs_exist_ok=True)
    return "mathjax/MathJax.js?config=TeX-AMS-MML_HTMLorMML-full,Safe"


def run_notebooks(out: Path, quick: bool = False, timeout: int = 3600) -> list[Path]:
    import nbformat
    from nbclient import NotebookClient
    from nbconvert import HTMLExporter
    from tqdm import tqdm

    os.environ.setdefault("MUJOCO_GL", "egl")
    if quick:
        os.environ["VICESBOOK_QUICK"] = "1"
    notebooks = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.ipynb"))
    if not notebooks:
        raise FileNotFoundError(f"no notebooks found in {ROOT / 'notebooks'}")
    print(f"main job: {len(notebooks)} notebooks -> HTML in {out.resolve()}; open "
          f"{notebooks[0].stem}.html first{' (quick mode)' if quick else ''}", flush=True)
    out.mkdir(parents=True, exist_ok=True)
    mathjax_url = local_mathjax(out)
    written = []
    for path in tqdm(notebooks, desc="notebooks", unit="nb"):
        nb = nbformat.read(path, as_version=4)
        NotebookClient(nb, timeout=timeout, kernel_name="python3",
                       resources={"metadata": {"path": str(path.parent)}}).execute()
        html, _ = HTMLExporter(mathjax_url=mathjax_url).from_notebook_node(nb)
        target = out / (path.stem + ".html")
        target.write_text(html, encoding="utf-8")
        written.append(target)
    return written


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Execute the notebooks and write HTML.")
    parser.add_argument("--out", default=str(ROOT / "out" / "notebooks"))
    parser.add_argument("--quick", action="store_true", help="small budgets (as in CI)")
    args = parser.parse_args(argv)
    written = run_notebooks(Path(args.out), quick=args.quick)
    print("executed notebooks written as HTML to:", Path(args.out).resolve(),
          "- open 00_start_here.html first (07_findings.html has the results)")
    for path in written:
        print("  ", path.name)
    print("open them in a browser, or run `.venv/bin/jupyter lab notebooks/` to step through.")


if __name__ == "__main__":
    main(sys.argv[1:])
