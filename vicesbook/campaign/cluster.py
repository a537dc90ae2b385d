"""Campaign items on a Ray cluster whose nodes share no disk.

``campaign run --backend ray`` runs each work item as a Ray task. Nothing assumes that a worker
node can see the driver's data root, or that the code is installed where the driver has it:

* **Code.** The driver ships its ``vicesbook`` package with Ray's ``runtime_env``
  (``py_modules``); each task runs the item's subprocess on that copy, and records the driver's
  code version (``VICESBOOK_CODE_VERSION``), since the copy has no git history. The
  dependencies (MuJoCo, torch, ...) must be installed on every node: a task first compares the
  node's versions with the driver's and fails with both lists if they differ.
* **Inputs.** The driver sends what the item reads, as one in-memory tar: the item's run
  directory (its checkpoint, when resuming) and, for a continued phase that has not started, the
  run it continues from. The task unpacks it into a scratch directory on its node (under
  ``VICESBOOK_SCRATCH`` or the system's temporary directory) and removes it at the end.
* **Results.** The task is a Ray generator: every ``snapshot_seconds`` while the item runs, and
  once at its end, it yields the files of the run directory that changed (checkpoint, metrics,
  config, ``done.json``, evaluation tables), and at the end the exit code and the item's log. The
  driver writes each file into its data root atomically (a temporary file, then a rename;
  ``done.json`` and ``skipped.json`` last), so its copy is always one the item wrote.
* **Resume.** A task is never retried by Ray: when a node dies mid-item, the driver still holds
  the item's last snapshot, so the item is ``partial`` there and the scheduler starts it again,
  anywhere, from that checkpoint (iterations are pure functions of the checkpoint, so the
  finished run's metrics are those of an uninterrupted one). After ``MAX_LOST`` lost attempts
  the item is recorded as failed.

``prefer``: the name of a custom node resource (``ray start --resources '{"big": 1}'``); items
then go to alive nodes that have it, while they have room, and elsewhere otherwise (Ray's soft
node affinity).
"""

from __future__ import annotations

import io
import os
import shutil
import tarfile
import tempfile
import threading
import time
from pathlib import Path

from vicesbook.campaign.execute import _item_command, _item_log, _run_subprocess
from vicesbook.campaign.plan import _source_item, load_plan, work_items

SNAPSHOT_SECONDS = 30.0  # how often a running item sends its changed files to the driver
MAX_LOST = 3  # lost attempts (a node died) before an item is recorded as failed
LAST = ("done.json", "skipped.json")  # written last: they mark a run or item as finished


def _skip(name: str) -> bool:
    """Files that are never results: temporaries of atomic writes, locks, hidden files."""
    return name.startswith(".") or name.endswith((".tmp", ".lock"))


def scan(root: Path, folders) -> dict[str, tuple[int, int]]:
    """``{relative path: (size, mtime_ns)}`` of the files under ``folders`` (relative to root)."""
    out = {}
    for folder in folders:
        base = root / folder
        if not base.is_dir():
            continue
        for path in sorted(base.rglob("*")):
            if path.is_file() and not _skip(path.name):
                st = path.stat()
                out[path.relative_to(root).as_posix()] = (st.st_size, st.st_mtime_ns)
    return out


def pack(root: Path, names) -> bytes:
    """The files ``names`` (relative to ``root``) as an uncompressed tar in memory (checkpoints
    barely compress); a file that vanished in between is left out."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        for name in names:
            try:
                data = (root / name).read_bytes()
            except FileNotFoundError:
                continue
            info = tarfile.TarInfo(name)
            info.size, info.mtime = len(data), int(time.time())
            tar.addfile(info, io.BytesIO(data))
    return buf.getvalue()


def unpack(data: bytes, root: Path) -> list[str]:
    """Write the tar ``data`` under ``root``, each file atomically, the ``LAST`` files last.
    Returns the names written; refuses names that would land outside ``root``."""
    root = Path(root).resolve()
    with tarfile.open(fileobj=io.BytesIO(data), mode="r") as tar:
        members = [m for m in tar.getmembers() if m.isfile()]
        members.sort(key=lambda m: Path(m.name).name in LAST)
        written = []
        for m in members:
            target = (root / m.name).resolve()
            if root not in target.parents:
                raise ValueError(f"refusing to write {m.name!r} outside {root}")
            target.parent.mkdir(parents=True, exist_ok=True)
            tmp = target.with_name(f".{target.name}.{os.getpid()}.part")
            tmp.write_bytes(tar.extractfile(m).read())
            os.replace(tmp, target)
            written.append(m.name)
    return written


def item_folders(plan, item) -> list[str]:
    """The folders (relative to the plan's root) that ``item`` reads and writes: its run
    directory, and the run a continued phase starts from, until it has started."""
    run_dir = item.run_dir(plan)
    folders = [run_dir]
    if item.kind == "continue" and not (run_dir / "checkpoint.pt").exists():
        folders.append(_source_item(plan, item).run_dir(plan))
    return [f.relative_to(plan.root).as_posix() for f in folders]


def _versions() -> dict:
    from vicesbook.experiments.provenance import software
    return software()


def _node_name() -> str:
    try:
        import ray
        return ray.get_runtime_context().get_node_id()
    except Exception:  # noqa: BLE001 - outside Ray (tests of the generator itself)
        return "local"


def remote_item(item_id: str, plan_name: str, plan_text: str, folders: list[str],
                inputs: bytes, deadline: float, kill_at: float, code_version: str,
                versions: dict, snapshot_seconds: float = SNAPSHOT_SECONDS):
    """The body of one item's Ray task (a generator), run on whichever node Ray picks.

    Yields ``("start", node, scratch, module)``, then ``("files", tar bytes)`` whenever files
    of the item's folders changed, then ``("end", exit code, last error line, log text)``."""
    import vicesbook

    mine = _versions()
    if mine != versions:
        diff = {k: (versions.get(k), mine.get(k)) for k in set(mine) | set(versions)
                if mine.get(k) != versions.get(k)}
        yield ("end", 3, f"node {_node_name()} has other software than the driver "
                         f"(driver, node): {diff}; install the same environment.txt on every "
                         f"node", "")
        return
    parent = os.environ.get("VICESBOOK_SCRATCH") or None
    if parent:
        Path(parent).mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix="vicesbook-item-", dir=parent))
    try:
        root = scratch / "root"
        root.mkdir()
        (root / plan_name).write_text(plan_text)
        unpack(inputs, root)
        module = Path(vicesbook.__file__).resolve().parent
        yield ("start", _node_name(), str(scratch), str(module))
        plan = load_plan(root / plan_name, root)
        item = next(it for it in work_items(plan) if it.id == item_id)
        seen = scan(root, folders)
        env = {"VICESBOOK_CODE_VERSION": code_version,
               "PYTHONPATH": os.pathsep.join([str(module.parent)] + [
                   p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])}
        result = {}
        log = scratch / "item.log"
        runner = threading.Thread(target=lambda: result.update(rc=_run_subprocess(
            _item_command(plan, item, deadline), str(log), kill_at, env)))
        runner.start()
        while True:
            runner.join(timeout=snapshot_seconds)
            now = scan(root, folders)
            changed = [name for name, stamp in now.items() if seen.get(name) != stamp]
            if changed:
                yield ("files", pack(root, changed))
                seen = now
            if not runner.is_alive():
                break
        rc, error = result.get("rc", (1, "the item's runner thread died"))
        end = ("end", rc, error, log.read_text() if log.exists() else "")
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    yield end  # after the clean-up: the driver may stop the cluster once it has this


class RayItems:
    """The driver's side: submits items as Ray generator tasks and applies what they send.

    Args:
        plan: the campaign plan (its root receives the results).
        deadline, kill_at: ``time.time()`` of the items' deadline and of their hard stop.
        address: the cluster (``ray start --head`` prints it); None starts a local instance.
        prefer: a custom resource name; items go to alive nodes that have it while they can.
        snapshot_seconds: how often a running item sends its changed files.
    """

    def __init__(self, plan, deadline: float, kill_at: float, address: str | None = None,
                 prefer: str | None = None, snapshot_seconds: float = SNAPSHOT_SECONDS,
                 say=print) -> None:
        import vicesbook
        from vicesbook.experiments.provenance import code_version
        from vicesbook.experiments.sweep import import_ray

        self.ray = ray = import_ray()
        package = Path(vicesbook.__file__).resolve().parent
        ray.init(address=address, ignore_reinit_error=True, include_dashboard=False,
                 log_to_driver=False,
                 runtime_env={"py_modules": [str(package)],
                              "excludes": ["__pycache__", "*.pyc", "*.nbi", "*.nbc"]})
        self.plan, self.deadline, self.kill_at = plan, deadline, kill_at
        self.prefer, self.snapshot_seconds, self.say = prefer, float(snapshot_seconds), say
        self.code_version, self.versions = code_version(), _versions()
        self.lost: dict[str, int] = {}
        self._remote = ray.remote(num_cpus=1, max_retries=0)(remote_item)
        self._turn = 0

    def _strategy(self):
        """Soft affinity to an alive node with the preferred resource (round robin), if any."""
        if not self.prefer:
            return None
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy
        nodes = sorted(n["NodeID"] for n in self.ray.nodes()
                       if n.get("Alive") and self.prefer in n.get("Resources", {}))
        if not nodes:
            return None
        self._turn += 1
        return NodeAffinitySchedulingStrategy(node_id=nodes[self._turn % len(nodes)], soft=True)

    def submit(self, item):
        plan = self.plan
        folders = item_folders(plan, item)
        inputs = pack(plan.root, scan(plan.root, folders))
        options = {}
        strategy = self._strategy()
        if strategy is not None:
            options["scheduling_strategy"] = strategy
        return self._remote.options(**options).remote(
            item.id, plan.path.name, plan.path.read_text(), folders, inputs, self.deadline,
            self.kill_at, self.code_version, self.versions, self.snapshot_seconds)

    def poll(self, running: dict, timeout: float) -> list:
        """Apply what the running items sent within ``timeout`` s; returns ``(handle, (rc,
        error))`` for each item that ended, ``rc`` None for one whose node was lost (it is left
        ``partial``, to be started again) and 1 once it has been lost ``MAX_LOST`` times."""
        ray = self.ray
        ready, _ = ray.wait(list(running), num_returns=1, timeout=timeout)
        finished = []
        for gen in ready:
            item = running[gen]
            try:
                message = ray.get(next(gen))
            except StopIteration:
                finished.append((gen, (1, "the item's task ended without a result")))
                continue
            except ray.exceptions.RayError as e:
                self.lost[item.id] = n = self.lost.get(item.id, 0) + 1
                first = str(e).split(". ")[0].splitlines()[0] if str(e).strip() else ""
                why = f"{type(e).__name__}: {first}"
                if n >= MAX_LOST:
                    finished.append((gen, (1, f"lost {n} times; last: {why}")))
                else:
                    finished.append((gen, (None, why)))
                continue
            kind = message[0]
            if kind == "start":
                _, node, scratch, module = message
                self.say(f"  {item.id} on node {node[:12]} (scratch {scratch}, code {module})")
            elif kind == "files":
                unpack(message[1], self.plan.root)
            else:  # "end"
                _, rc, error, log_text = message
                self._append_log(item, log_text)
                finished.append((gen, (rc, error)))
        return finished

    def _append_log(self, item, text: str) -> None:
        if not text:
            return
        log = _item_log(self.plan, item)
        log.parent.mkdir(parents=True, exist_ok=True)
        with open(log, "a") as out:
            out.write(text)

    def close(self) -> None:
        self.ray.shutdown()
