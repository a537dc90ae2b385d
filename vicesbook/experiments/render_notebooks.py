"""Render the notebooks: execute the notebook series headless and write it as HTML with its
outputs. This is the README's *main job* (``make run``).

    python -m vicesbook.experiments.render_notebooks [--out out/notebooks] [--quick | --full]

The notebooks are the checkout's ``notebooks/`` (and the HTML goes to its ``out/notebooks`` by
default): an installed vicesbook without a checkout gets a clear error. Each
``notebooks/NN_*.ipynb`` runs top to bottom in a fresh kernel (MUJOCO_GL=egl); the executed
notebook is saved as HTML (plots and videos embedded) under ``--out``. The notebooks read their
mode from ``VICESBOOK_MODE`` (:func:`vicesbook.notebook_mode`):

* ``default``: every figure and table from ``data/`` at full size, the live computations at
  full size, and the live training of notebook 03 short (30,000 steps, about a minute);
* ``full`` (``--full``): the same, with notebook 03 training 200,000 steps (~5-13 min);
* ``quick`` (``--quick``, and CI's nbval run through ``VICESBOOK_QUICK=1``): small grids,
  videos and budgets everywhere.

While it runs it shows a bar per notebook (its code cells, with the time the same notebook
took last time, from ``--out``/timings.json), and the live training's own progress in that
bar's postfix.

The math renders offline: a local copy of MathJax 2.7 (from the ``jupyter-server-mathjax``
package) is copied next to the HTML files (``--out``/mathjax) and the pages load it from there.
"""

from __future__ import annotations

import argparse
import html
import json
import os
import shutil
import sys
import time
from pathlib import Path

from vicesbook.paths import PACKAGE, checkout_root


def local_mathjax(out: Path) -> str:
    """Copy MathJax (jupyter-server-mathjax's static files) to ``out/mathjax``; returns the URL,
    relative to the HTML files, that the exported pages load it from."""
    import jupyter_server_mathjax

    source = Path(jupyter_server_mathjax.__file__).parent / "static"
    target = out / "mathjax"
    if not (target / "MathJax.js").exists():
        shutil.copytree(source, target, dirs_exist_ok=True)
    return "mathjax/MathJax.js?config=TeX-AMS-MML_HTMLorMML-full,Safe"


def _client_class():
    """nbclient's NotebookClient, showing the live progress of a running cell: a tqdm bar the
    cell draws (as text on stderr, or as a Jupyter widget) goes into ``self.bar``'s postfix."""
    from nbclient import NotebookClient

    class Client(NotebookClient):
        bar = None

        def _show(self, text: str) -> None:
            text = html.unescape(text).replace("\r", "\n").strip().splitlines()
            if self.bar is not None and text and ("it/s" in text[-1] or "step" in text[-1]):
                self.bar.set_postfix_str(text[-1].strip()[-90:], refresh=True)

        def process_message(self, msg, cell, cell_index):
            content = msg.get("content", {})
            if msg.get("msg_type") == "stream" and content.get("name") == "stderr":
                self._show(content.get("text", ""))
            elif msg.get("msg_type") == "comm_msg":  # tqdm.notebook's widgets
                for value in content.get("data", {}).get("state", {}).values():
                    if isinstance(value, str) and "[" in value:
                        self._show(value)
            return super().process_message(msg, cell, cell_index)

    return Client


MODES = ("quick", "default", "full")


def _checkout() -> Path:
    """The vicesbook checkout (the notebooks and ``out/`` live there), or a clear error."""
    root = checkout_root()
    if root is None:
        raise FileNotFoundError(f"the notebooks are part of a vicesbook checkout; this vicesbook "
                                f"is installed at {PACKAGE} outside one: clone the repository "
                                f"and run this from there")
    return root


def run_notebooks(out: Path, mode: str = "default", timeout: int = 3600,
                  folder: Path | None = None) -> list[Path]:
    """Execute ``folder``'s (default ``notebooks/``) ``NN_*.ipynb`` in ``mode``, each in a
    fresh kernel, and write them as HTML to ``out``; returns the HTML paths."""
    import tempfile

    import nbformat
    from nbconvert import HTMLExporter
    from tqdm import tqdm
    from traitlets.config import Config

    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}; choose one of {', '.join(MODES)}")
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ["VICESBOOK_MODE"] = mode
    os.environ["VICESBOOK_QUICK"] = "1" if mode == "quick" else "0"
    folder = Path(folder) if folder is not None else _checkout() / "notebooks"
    notebooks = sorted(folder.glob("[0-9][0-9]_*.ipynb"))
    if not notebooks:
        raise FileNotFoundError(f"no notebooks found in {folder}")
    out.mkdir(parents=True, exist_ok=True)
    timings_path = out / "timings.json"
    timings = json.loads(timings_path.read_text()) if timings_path.exists() else {}
    before = timings.get(mode, {})
    expected = sum(before.get(p.stem, 0.0) for p in notebooks)
    print(f"main job ({mode} mode): {len(notebooks)} notebooks -> HTML in {out.resolve()}; "
          f"open {notebooks[0].stem}.html first"
          + (f"; ~{expected / 60:.0f} min, as last time" if expected else ""), flush=True)
    mathjax_url = local_mathjax(out)
    client_class = _client_class()
    written = []
    for k, path in enumerate(notebooks):
        nb = nbformat.read(path, as_version=4)
        cells = sum(c.cell_type == "code" for c in nb.cells)
        last = before.get(path.stem)
        desc = f"{k + 1}/{len(notebooks)} {path.stem}" + (f" (~{last:.0f} s)" if last else "")
        started = time.time()
        with tqdm(total=cells, desc=desc, unit="cell", dynamic_ncols=True) as bar, \
                tempfile.TemporaryDirectory(prefix="vicesbook-kernel-") as sockets:
            # the kernel talks over local sockets (ipykernel warns about unencrypted TCP)
            ipc = Config({"KernelManager": {"transport": "ipc",
                                            "ip": os.path.join(sockets, "kernel")}})
            client = client_class(nb, timeout=timeout, kernel_name="python3", config=ipc,
                                  resources={"metadata": {"path": str(path.parent)}},
                                  on_cell_executed=lambda **kw: (
                                      bar.update() if kw["cell"].cell_type == "code" else None))
            client.bar = bar
            client.execute()
        timings.setdefault(mode, {})[path.stem] = round(time.time() - started, 1)
        timings_path.write_text(json.dumps(timings, indent=1))
        html_text, _ = HTMLExporter(mathjax_url=mathjax_url).from_notebook_node(nb)
        target = out / (path.stem + ".html")
        target.write_text(html_text, encoding="utf-8")
        written.append(target)
    return written


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Execute the notebooks and write HTML.")
    parser.add_argument("--out", default=None, help="default: the checkout's out/notebooks")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--quick", action="store_true", help="small budgets (as in CI)")
    which.add_argument("--full", action="store_true",
                       help="notebook 03's live training at its full 200,000 steps")
    args = parser.parse_args(argv)
    mode = "quick" if args.quick else "full" if args.full else "default"
    try:
        out = Path(args.out) if args.out else _checkout() / "out" / "notebooks"
    except FileNotFoundError as e:
        parser.error(str(e))
    started = time.time()
    written = run_notebooks(out, mode=mode)
    print("executed notebooks written as HTML to:", out.resolve(),
          "- open 00_start_here.html first (07_findings.html has the results)")
    for path in written:
        print("  ", path.name)
    print(f"took {(time.time() - started) / 60:.1f} min. Open them in a browser, or run "
          "`.venv/bin/jupyter lab notebooks/` to step through.")


if __name__ == "__main__":
    main(sys.argv[1:])
