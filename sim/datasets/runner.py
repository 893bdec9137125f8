"""Where the shards of a data set are made: this process, a pool of worker processes, or a Ray
cluster (issue 16). The work is the same everywhere: a picklable task whose ``run(state)`` makes
one shard (its item folders, then its record) and returns a :class:`ShardOutcome`; ``state`` is a
dict the task may keep per worker process (a render context, a model cache). Workers write their
shards themselves, so a shard finished is kept whatever happens to the parent afterwards.

- ``workers == 1``: in this process, one shard after the other.
- ``workers > 1``: a ``spawn`` process pool (each worker opens its own EGL context from a clean
  process); each worker's software rasteriser gets cores / workers threads. A worker that dies
  (SIGKILL, the OOM killer) ends the run with a one-line WorkerLostError; the shards finished
  are kept and the same command resumes. Resume only once the old run's processes are gone.
- ``ray``: ``"auto"`` (or ``"local"``) starts a Ray instance on this machine, anything else is the
  address of a running cluster (``ray start --head`` prints it); one CPU per task. The output
  folder must then be on storage every node sees (NFS, a mounted bucket). Ray is an optional
  extra: ``pip install .[ray]``.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Callable, Protocol

from mvrope.errors import ConfigError, WorkerLostError

log = logging.getLogger(__name__)

ProgressCallback = Callable[[int, int], None]


@dataclass
class ShardOutcome:
    """What one shard made: ``units`` (frames or images), ``skipped`` items (index -> why) and
    seconds per stage where the kind keeps them."""

    shard: int
    units: int
    skipped: dict[int, str] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)


class ShardTask(Protocol):
    shard_index: int
    units: int

    def run(self, state: dict) -> ShardOutcome:
        ...


_STATE: dict = {}


def _init_worker(threads: int | None) -> None:
    if threads is not None:
        os.environ["LP_NUM_THREADS"] = str(threads)  # llvmpipe's rasteriser threads, read at context creation
    logging.getLogger("sim.physics").setLevel(logging.ERROR)  # unsettled scenes are counted, not warned about


def _run_in_worker(task: ShardTask) -> ShardOutcome:
    return task.run(_STATE)


def _close_state(state: dict) -> None:
    for value in state.values():
        close = getattr(value, "close", None)
        if callable(close):
            close()
    state.clear()


def run_shards(tasks: list, workers: int = 1, ray_address: str | None = None,
               progress: ProgressCallback | None = None, done_units: int = 0,
               total_units: int | None = None) -> list[ShardOutcome]:
    """Run every task; ``progress(done, total)`` after each shard (``done_units`` already made)."""
    total = total_units if total_units is not None else done_units + sum(t.units for t in tasks)
    done = done_units
    outcomes = []

    def finished(outcome: ShardOutcome) -> None:
        nonlocal done
        outcomes.append(outcome)
        done += outcome.units
        if progress is not None:
            progress(done, total)

    if progress is not None:
        progress(done, total)
    if ray_address is not None:
        for outcome in _run_on_ray(tasks, ray_address):
            finished(outcome)
    elif workers <= 1 or len(tasks) <= 1:
        state: dict = {}
        try:
            for task in tasks:
                finished(task.run(state))
        finally:
            _close_state(state)
    else:
        threads = max(1, (os.cpu_count() or 1) // workers)
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"), initializer=_init_worker,
                                 initargs=(threads,)) as pool:
            futures = [pool.submit(_run_in_worker, task) for task in tasks]
            try:
                for future in as_completed(futures):
                    finished(future.result())
            except BrokenProcessPool:
                for future in futures:
                    future.cancel()
                raise WorkerLostError(f"a worker process died (killed or out of memory) after {len(outcomes)} of "
                                      f"{len(tasks)} shards; the finished shards are kept: run the same command "
                                      f"again to resume") from None
    return sorted(outcomes, key=lambda o: o.shard)


def check_ray(address: str) -> None:
    """A one-line ConfigError unless Ray is installed and ``address`` is auto, local or a head node
    that answers: checked before anything is written."""
    try:
        import ray  # noqa: F401
    except ImportError:
        raise ConfigError("--ray: Ray is not installed (it is an optional extra: pip install '.[ray]')") from None
    if address not in ("auto", "local"):
        _check_reachable(address)


def _run_on_ray(tasks: list, address: str):
    """Yield each task's outcome as its Ray task finishes."""
    check_ray(address)
    import ray

    started_here = not ray.is_initialized()
    if started_here:
        local = address in ("auto", "local")
        try:
            ray.init(address=None if local else address, include_dashboard=False, log_to_driver=False,
                     runtime_env={"env_vars": {"LP_NUM_THREADS": "1"}}, logging_level=logging.WARNING)
        except Exception as exc:  # Ray raises ConnectionError, ValueError, RuntimeError ... for a bad address
            reason = " ".join(str(exc).split())[:200]
            raise ConfigError(f"--ray {address}: cannot start or reach a Ray cluster: {reason}") from None
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(_run_on_ray_worker)
        pending = [remote.remote(task) for task in tasks]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            yield ray.get(ready[0])
    finally:
        if started_here:
            ray.shutdown()


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """A one-line ConfigError unless the head node's port at ``address`` ([ray://]host:port) answers
    (Ray itself retries an unreachable address for minutes)."""
    import socket

    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise ConfigError(f"--ray {address}: expected auto or HOST:PORT of a running cluster (ray start --head prints it)")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise ConfigError(f"--ray {address}: no Ray cluster answers there ({exc.strerror or exc})") from None


def _run_on_ray_worker(task: ShardTask) -> ShardOutcome:
    """One shard in a Ray worker process (which keeps its state between the tasks it runs)."""
    _init_worker(None)
    return task.run(_STATE)
