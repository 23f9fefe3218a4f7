"""Run a sweep's tasks on Dask (a local cluster on loopback, or an existing scheduler) or in this process.

Results are streamed: each finished run is appended to the results CSV and flushed, so an interrupted sweep
keeps every completed row and ``--resume`` skips them. At the end the file is rewritten in index order.
The local cluster is Dask's ``LocalCluster``: one single-threaded worker process per core, scheduler and workers
bound to 127.0.0.1, no dashboard (their HTTP ports, on 127.0.0.1 too, serve only ``/health``); its worker
processes are forked on Linux when this process holds no rclpy (else spawned: :func:`worker_config`) and import
no ROS. Each row carries ``spec``, a hash of what made it (the scenario's
text, the run's ``--set`` items, the duration, the sweep's grid or samples), so that ``--resume`` refuses the rows
of another sweep (docs/sweep.md, "Resume").
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import gc
import logging
import math
import os
import re
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import SweepError
from .task import RunTask, run_one

__all__ = ["SweepSummary", "dask_executor", "read_results", "run_tasks", "tasks_for"]

FIXED = ["index"]
TAIL = ["status", "error", "spec", "wall_s"]
SCHEDULER_TIMEOUT = 5.0  # s to reach a scheduler given by address before the sweep is refused
# what --scheduler takes: [tcp|tls://]HOST:PORT (Dask's own parser would read "notaurl" as an address)
_ADDRESS = re.compile(r"^(?:(?:tcp|tls)://)?(?:\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):\d{1,5}$")


@dataclass
class SweepSummary:
    """What ``--json`` prints."""

    runs: int
    ok: int
    failed: int
    engine: str
    workers: int
    scheduler: str
    wall_s: float
    skipped: int = 0
    failures: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """The JSON summary."""
        return {
            "runs": self.runs,
            "ok": self.ok,
            "failed": self.failed,
            "skipped": self.skipped,
            "engine": self.engine,
            "workers": self.workers,
            "scheduler": self.scheduler,
            "wall_s": round(self.wall_s, 3),
        }


def _cell(value: Any) -> str:
    if isinstance(value, float):  # numpy floats too: their repr would be np.float64(...)
        return repr(float(value))
    return "" if value is None else str(value)


def read_results(path: str | Path) -> tuple[list[str], list[dict[str, str]]]:
    """Read a results CSV: its header and rows (as text)."""
    try:
        with open(path, encoding="utf-8", newline="") as fh:
            reader = csv.DictReader(fh)
            rows = list(reader)
            return list(reader.fieldnames or []), rows
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise SweepError(f"{path}: cannot read the results file ({exc})") from None


class _Results:
    """The results CSV: the rows a resumed sweep keeps, then appended one row at a time."""

    def __init__(
        self, path: Path, header: list[str], resume: bool, overwrite: bool, specs: dict[int, str] | None = None
    ) -> None:
        self.path = path
        self.header = header
        self.done: dict[int, dict[str, str]] = {}
        self.fh: Any = None
        if path.is_dir():
            raise SweepError(f"{path}: is a directory (--out names the results file)")
        if path.exists() and resume:
            old_header, rows = read_results(path)
            if old_header != header:
                raise SweepError(
                    f"{path}: --resume: its columns differ from this sweep's (another sweep's results, or one made "
                    "before rows carried their spec): --overwrite runs this sweep from the start, or give another --out"
                )
            for row in rows:
                if None in row or None in row.values():
                    continue  # a row cut short by a kill: run it again
                try:
                    self.done[int(row["index"])] = row
                except ValueError:
                    continue
            if specs is not None and "spec" in header:
                foreign = [i for i, row in self.done.items() if specs.get(i) != row.get("spec")]
                if foreign:
                    raise SweepError(
                        f"{path}: --resume: {len(foreign)} of its {len(self.done)} completed rows were made by "
                        "another sweep (the scenario, a --set or --grid value, the samples or --duration "
                        "changed; first: run "
                        f"{min(foreign)}): --overwrite runs this sweep from the start, or give another --out"
                    )
        elif path.exists() and not overwrite:
            raise SweepError(f"{path} exists: --resume skips its completed rows, --overwrite replaces it")

    def _full(self, exc: OSError) -> SweepError:
        """The one-line error of a write that failed (a full disk): what the file still holds."""
        return SweepError(
            f"{self.path}: cannot write ({exc.strerror or exc}); the rows written before are kept "
            "(--resume runs the rest)"
        )

    def open(self) -> None:
        """Start the file: the header and the kept rows."""
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.fh = open(self.path, "w", encoding="utf-8", newline="")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise SweepError(f"{self.path}: cannot write ({exc.strerror})") from None
        self.writer = csv.writer(self.fh, lineterminator="\n")
        try:
            self.writer.writerow(self.header)
            for index in sorted(self.done):
                self.writer.writerow([self.done[index].get(k, "") for k in self.header])
            self.fh.flush()
        except OSError as exc:
            raise self._full(exc) from None

    def add(self, row: dict[str, Any]) -> None:
        """Append one finished run and flush it to the file."""
        try:
            self.writer.writerow([_cell(row.get(k)) for k in self.header])
            self.fh.flush()
        except OSError as exc:
            raise self._full(exc) from None
        self.done[int(row["index"])] = {k: _cell(row.get(k)) for k in self.header}

    def close(self, sort: bool) -> None:
        """Close the file; ``sort``: rewrite it in index order (every row exactly once).

        The sorted copy is written beside it and renamed over it only when complete, so a write that fails
        (a full disk) leaves the streamed file as it was: every finished row, in the order they finished.
        """
        if self.fh is None:
            return
        fh, self.fh = self.fh, None
        try:
            fh.close()
        except OSError as exc:  # its buffer could not be flushed: the rows flushed before are on disk
            if sort:
                raise self._full(exc) from None
            return
        if not sort:
            return
        tmp: Path | None = None
        try:
            out, tmp = _sorted_file(self.path)
            with out:
                w = csv.writer(out, lineterminator="\n")
                w.writerow(self.header)
                for index in sorted(self.done):
                    w.writerow([self.done[index].get(k, "") for k in self.header])
            os.replace(tmp, self.path)
        except OSError as exc:
            if tmp is not None:
                with contextlib.suppress(OSError):
                    tmp.unlink()
            raise SweepError(
                f"{self.path}: cannot rewrite it in index order ({exc.strerror or exc}); its "
                f"{len(self.done)} rows are kept in the order they finished"
            ) from None


def _sorted_file(path: Path) -> tuple[Any, Path]:
    """A new file beside ``path`` for its sorted copy (a fresh name: an existing file or link is never followed)."""
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    return os.fdopen(fd, "w", encoding="utf-8", newline=""), Path(name)


def _progress(total: int, initial: int) -> Any:
    from tqdm import tqdm

    return tqdm(
        total=total, initial=initial, unit="run", dynamic_ncols=True, disable=not sys.stderr.isatty(), file=sys.stderr
    )


def worker_config() -> dict[str, Any]:
    """The Dask settings of the local cluster's workers (docs/sweep.md, "Speed").

    - The worker's statistical profiler is off: it samples the task thread's stack every 10 ms, and a run is
      Python between short C calls, so each sample waits for the GIL the run holds (measured: the 16 runs
      of the benchmark took 31 s of worker time with it, 24-29 s without, against 20-26 s one after another).
    - The event loops' housekeeping is slowed: the tick watchdog (20 ms), the system monitor (0.5 s) and the
      memory monitor (0.1 s) wake each worker's event-loop thread, which then takes the GIL from the run.
    - The worker processes are forked where that is safe (Linux, no rclpy in this process: a fork of a process
      with DDS threads is not): they start in about 0.5 s instead of 1.4 s and inherit the loaded kernel.
    """
    cfg: dict[str, Any] = {
        # Dask's scheduler and workers open an HTTP port even without a dashboard (the scheduler's on 8787, or a
        # free one, the workers' on free ones), on the cluster's host (127.0.0.1); it serves only /health here
        "distributed.scheduler.http.routes": ["distributed.http.health"],
        "distributed.worker.http.routes": ["distributed.http.health"],
        "distributed.worker.profile.enabled": False,
        "distributed.admin.tick.interval": "500ms",
        "distributed.admin.system-monitor.interval": "5s",
        "distributed.worker.memory.monitor-interval": "1s",
    }
    if sys.platform.startswith("linux") and "rclpy" not in sys.modules:
        cfg["distributed.worker.multiprocessing-method"] = "fork"
    return cfg


def _client(workers: int, scheduler: str | None) -> tuple[Any, Any, int, str]:
    """A Dask client: on ``scheduler``, or on a new LocalCluster of ``workers`` processes on loopback."""
    import dask
    from dask.distributed import Client, LocalCluster

    if scheduler:
        check_scheduler(scheduler)
        try:
            client = Client(scheduler, timeout=SCHEDULER_TIMEOUT)
        except (OSError, TimeoutError) as exc:
            raise SweepError(
                f"--scheduler {scheduler}: cannot reach the scheduler ({' '.join(str(exc).split())})"
            ) from None
        n = len(client.scheduler_info().get("workers", {}))
        if n == 0:
            client.close()
            raise SweepError(f"--scheduler {scheduler}: the scheduler has no workers")
        return client, None, n, scheduler
    cfg = worker_config()
    forked = cfg.get("distributed.worker.multiprocessing-method") == "fork"
    if forked:  # the forked workers' collector then skips what they inherit (no copy-on-write of every page it visits)
        gc.freeze()
    try:
        with dask.config.set(cfg):
            cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
    finally:
        if forked:
            gc.unfreeze()
    client = Client(cluster)
    return client, cluster, workers, str(cluster.scheduler_address)


def check_address(address: str) -> None:
    """Refuse (one line) a ``--scheduler`` that is not ``[tcp://|tls://]HOST:PORT``."""
    if not _ADDRESS.match(address):
        raise SweepError(f"--scheduler {address!r}: not a scheduler address (expected tcp://HOST:PORT)")


def check_scheduler(address: str, timeout: float = SCHEDULER_TIMEOUT) -> None:
    """Refuse an address that is not ``[tcp://]HOST:PORT`` or where no Dask scheduler answers within ``timeout``.

    Dask's client waits on its handshake without a deadline of its own, so a server that accepts the
    connection and never answers (an HTTP server, a silent listener) would hold the sweep; this asks the
    address who it is, under one deadline for the connection and the answer together.

    Parameters
    ----------
    address: what ``--scheduler`` was given.
    timeout: s for the whole exchange.

    Returns
    -------
    None; raises :class:`SweepError` (one line) when the address is refused.
    """
    check_address(address)
    from distributed.comm import connect

    async def identity() -> Any:
        comm = await connect(address, timeout=timeout)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            await comm.close()

    async def bounded() -> Any:
        return await asyncio.wait_for(identity(), timeout)

    try:
        answer = asyncio.run(bounded())
    except (asyncio.TimeoutError, TimeoutError):
        raise SweepError(
            f"--scheduler {address}: cannot reach the scheduler (no Dask answer within {timeout:g} s)"
        ) from None
    except Exception as exc:  # noqa: BLE001 - any failure of the exchange: not a scheduler we can use
        raise SweepError(
            f"--scheduler {address}: cannot reach the scheduler ({' '.join(str(exc).split()) or type(exc).__name__})"
        ) from None
    if not isinstance(answer, dict) or answer.get("type") != "Scheduler":
        raise SweepError(
            f"--scheduler {address}: cannot reach the scheduler (the server there is not a Dask scheduler)"
        )


@contextlib.contextmanager
def dask_executor(workers: int | None, scheduler: str | None) -> Iterator[tuple[Any, int, str]]:
    """A ``concurrent.futures``-style executor on Dask (the sweep's cluster), with its worker count and address.

    For other model evaluations that should run where the sweeps run (``softarm calibrate --workers/--scheduler``).
    """
    client, cluster, n, address = _client(workers or len(os.sched_getaffinity(0)), scheduler)
    try:
        yield client.get_executor(pure=False), n, address
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run_tasks(
    tasks: Sequence[RunTask],
    header: list[str],
    out: Path,
    *,
    workers: int,
    scheduler: str | None,
    resume: bool,
    overwrite: bool,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> SweepSummary:
    """Run every task not already in ``out``; stream the rows to ``out``; return the summary.

    ``workers = 0`` (and no scheduler) runs the tasks one after another in this process (the baseline of the
    sweep benchmark); otherwise Dask runs them. With a ``spec`` column in ``header``, ``resume`` keeps only
    rows whose spec is the task's at that index, and refuses a file holding any other.
    """
    results = _Results(out, header, resume, overwrite, {t.index: t.spec for t in tasks})
    todo = [t for t in tasks if t.index not in results.done]
    specs = {t.index: t.spec for t in tasks}
    skipped = len(tasks) - len(todo)
    wall = time.perf_counter()
    failed = [0]
    bar: Any = None

    def take(row: dict[str, Any]) -> None:
        row.setdefault("spec", specs[int(row["index"])])
        results.add(row)
        if row["status"] != "ok":
            failed[0] += 1
        bar.update(1)
        bar.set_postfix(failed=failed[0], refresh=False)
        if on_row is not None:
            on_row(row)

    client = cluster = None
    complete = False
    serial = workers == 0 and not scheduler
    if serial:
        engine, n_workers, address = "serial", 1, ""
    else:  # reach the cluster before anything is written: an unreachable scheduler starts nothing
        engine = "dask"
        client, cluster, n_workers, address = _client(workers, scheduler)
    try:
        results.open()
        bar = _progress(len(tasks), skipped)
        if serial:
            for task in todo:
                take(run_one(task))
        else:
            from dask.distributed import as_completed

            assert client is not None  # not serial: _client() gave one
            stamp = f"{os.getpid()}-{time.time_ns()}"
            by_key = {}
            for task in todo:
                future = client.submit(run_one, task, key=f"softarm-run-{task.index}-{stamp}", pure=False)
                by_key[future.key] = (future, task)
            for future in as_completed([f for f, _ in by_key.values()]):
                try:
                    row = future.result()
                except Exception as exc:  # noqa: BLE001 - a lost worker: that run's row says so
                    task = by_key[future.key][1]
                    row = {
                        "index": task.index,
                        **dict(task.values),
                        "spec": task.spec,
                        "status": type(exc).__name__,
                        "error": " ".join(str(exc).split()),
                        "wall_s": math.nan,
                    }
                take(row)
        complete = True
    finally:
        if bar is not None:
            bar.close()
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
        results.close(sort=complete)
    rows = [results.done[t.index] for t in tasks if t.index in results.done]
    ok = sum(1 for r in rows if r.get("status") == "ok")
    failures = [f"run {r['index']}: {r['status']}: {r['error']}" for r in rows if r.get("status") != "ok"]
    return SweepSummary(
        len(tasks), ok, len(rows) - ok, engine, n_workers, address, time.perf_counter() - wall, skipped, failures
    )


def tasks_for(
    runs: Iterable[Any],
    base_sets: Sequence[str],
    scenario_text: str,
    scenario_path: str,
    duration: float | None,
    csv_dir: Path | None,
    mcap_dir: Path | None,
    sweep: str = "",
) -> list[RunTask]:
    """The worker tasks of a sweep's runs (files named by each run's index and values); ``sweep``: the sweep's
    space as text (:attr:`RunTask.sweep`, part of every row's ``spec``)."""
    tasks = []
    for run in runs:
        name = run.name()
        tasks.append(
            RunTask(
                run.index,
                run.values,
                tuple(base_sets) + tuple(run.sets()),
                scenario_text,
                scenario_path,
                duration,
                str(csv_dir / f"{name}.csv") if csv_dir else None,
                str(mcap_dir / f"{name}.mcap") if mcap_dir else None,
                sweep,
            )
        )
    return tasks
