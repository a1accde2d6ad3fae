"""Where the runs of ``paperbot bench`` go: a pool of spawned processes, this process, or Ray tasks.

Every run is :func:`cell.runtime.bench_runs.run_one` with one torch thread, so its record is
the same wherever it ran; the records come back as runs finish.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from cell.runtime.bench_runs import BenchRun, run_one


def _execute(todo: Sequence[BenchRun], workers: int) -> Iterator[dict[str, Any]]:
    """The records of ``todo`` as runs finish: in spawned processes, or here one by one if ``workers`` is 1.

    In this process a run sets torch to one thread, as a worker does, so the results are the
    same; the caller's thread count is put back afterwards.
    """
    if workers == 1:
        import torch

        threads = torch.get_num_threads()
        try:
            for run in todo:
                yield run_one(run)
        finally:
            torch.set_num_threads(threads)
        return
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(
        max_workers=workers, mp_context=context, initializer=_exit_with_parent, initargs=(os.getpid(),)
    )
    try:
        futures = [pool.submit(run_one, run) for run in todo]
        for future in as_completed(futures):
            yield future.result()
    except BaseException:
        # Ctrl-C, a failed run, a consumer that stopped reading: the runs not started are dropped
        # and this process does not wait for the running ones; their workers end with it
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()


PARENT_POLL_S = 0.5


def _exit_with_parent(parent: int) -> None:
    """In a bench worker: end this process as soon as the bench process that started it is gone.

    A bench killed by a signal (SIGTERM, SIGKILL, a closed terminal) cannot stop its workers, and
    a worker would otherwise finish its run, and take the next, for nobody.
    """

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


RAY_LOCAL = "local"  #: ``--ray`` without an address: a Ray instance started here with ``workers`` CPUs


def _execute_on_ray(todo: Sequence[BenchRun], address: str, workers: int) -> Iterator[dict[str, Any]]:
    """The records of ``todo`` as Ray tasks finish, one CPU each, on ``address`` or a local Ray.

    A run is :func:`run_one` as in a pool worker (one torch thread, every draw from its seed), so
    its record is the same wherever it ran. On a cluster every node needs paperbot installed (the
    tasks import it); a Ray this call started is shut down afterwards, one already running is kept.
    """
    try:
        import ray
    except ImportError:
        raise ValueError(
            "bench --ray needs Ray, which is not installed: pip install 'paperbot[cluster]'"
        ) from None
    started_here = not ray.is_initialized()
    if started_here:
        options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
        if address == RAY_LOCAL:
            ray.init(
                num_cpus=workers, _node_ip_address="127.0.0.1", **options
            )  # a local Ray stays on loopback
        else:
            try:
                ray.init(address=address, **options)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise ValueError(f"bench --ray {address}: cannot connect to the Ray cluster: {exc}") from None
    try:
        task = ray.remote(num_cpus=1)(run_one)
        pending = [task.remote(run) for run in todo]
        while pending:
            finished, pending = ray.wait(pending, num_returns=1)
            yield ray.get(finished[0])
    finally:
        if started_here:
            ray.shutdown()
