"""
The one parallel engine of the project: Dask (``dask.distributed``), for sweeps, ``de_reproduce
--jobs`` and the replica evaluations of ``de_identify`` / ``de_tune``. A local cluster of one
worker process per core by default, or the cluster of a scheduler given by address. A scenario
task (:func:`submit`) is submitted once and Dask reruns it on another worker when its worker
dies (a row's ``attempts`` says so); :func:`parallel_map` maps a ROS-free function.
"""

from __future__ import annotations

import argparse
from contextlib import contextmanager
import os
import signal
import threading
from typing import Callable, Iterator

from de_bringup.sweep.task import run_task

CONNECT_TIMEOUT = 30.0  # s to reach a scheduler given by address


@contextmanager
def dask_client(scheduler: str | None, workers: int | None) -> Iterator[object]:
    """A ``distributed.Client``: on ``scheduler`` (``tcp://HOST:PORT``) or a local cluster."""
    from distributed import Client
    from distributed import LocalCluster

    if scheduler:
        client = Client(scheduler, timeout=CONNECT_TIMEOUT)
        try:
            yield client
        finally:
            client.close()
        return
    with _sigint_ignored():  # Ctrl-C is this process's: the workers it starts ignore it
        cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                               processes=True, dashboard_address=':0')
    client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


@contextmanager
def _sigint_ignored() -> Iterator[None]:
    """SIGINT ignored here meanwhile, so that the processes started inherit that."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def jobs_arguments(parser: argparse.ArgumentParser, what: str) -> None:
    """``--jobs N`` and ``--scheduler`` of a command whose ``what`` may run on Dask."""
    parser.add_argument('--jobs', type=jobs, default=1, metavar='N',
                        help=f'{what} on a local Dask cluster of N workers (default: 1, one '
                             'after the other in this process)')
    parser.add_argument('--scheduler', metavar='tcp://HOST:PORT',
                        help='an existing Dask scheduler: its workers run them')


def jobs(text: str) -> int:
    """``--jobs``: an integer in 1 .. 64."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected an integer, got {text!r}') from None
    if not 1 <= value <= 64:
        raise argparse.ArgumentTypeError(f'--jobs must be in 1 .. 64, got {value}')
    return value


def failed_row(spec: dict, reason: str) -> dict:
    return {'key': spec['key'], 'status': 'failed', 'reason': reason, 'metrics': {},
            'checks': {}, 'attempts': 0, 'worker': ''}


def submit(client, spec: dict, prefix: str = 'de-sweep'):
    """One scenario task (:func:`de_bringup.sweep.task.run_task`) on the cluster: its future."""
    return client.submit(run_task, spec, key=f'{prefix}-{spec["key"]}', pure=False)


def row_of(future, spec: dict) -> dict:
    """The row of a finished task's future; a task that raised is a failed row."""
    try:
        return future.result()
    except Exception as err:  # noqa: BLE001 - a task's failure is its row, not the end
        return failed_row(spec, f'{type(err).__name__}: {err}')


def run_on_dask(client, specs: list[dict], on_row: Callable[[dict], None]) -> None:
    """Submit every task; ``on_row`` gets each row as its task finishes."""
    from distributed import as_completed

    futures = {submit(client, spec): spec for spec in specs}
    try:
        for future in as_completed(futures):
            on_row(row_of(future, futures[future]))
    except KeyboardInterrupt:
        client.cancel(list(futures))
        raise


def run_serially(specs: list[dict], on_row: Callable[[dict], None]) -> None:
    """The same tasks one after the other in this process (the baseline)."""
    for spec in specs:
        try:
            on_row(run_task(spec))
        except Exception as err:  # noqa: BLE001 - as on Dask
            on_row(failed_row(spec, f'{type(err).__name__}: {err}'))


@contextmanager
def parallel_map(jobs: int, scheduler: str | None = None) -> Iterator[Callable]:
    """
    ``pmap(function, items, on_result=None)``: the results in the items' order, computed on a
    local cluster of ``jobs`` workers or on ``scheduler``'s, or here one after the other when
    ``jobs`` is 1 and no scheduler is given; ``on_result(index, result)`` as each ends. A
    function that raises raises here; Ctrl-C cancels what has not ended.
    """
    if scheduler is None and jobs == 1:
        def here(function, items, on_result=None):
            out = []
            for index, item in enumerate(items):
                out.append(function(item))
                if on_result is not None:
                    on_result(index, out[-1])
            return out
        yield here
        return
    from distributed import as_completed

    with dask_client(scheduler, jobs) as client:
        def on_dask(function, items, on_result=None):
            futures = client.map(function, list(items), pure=False)
            index = {future.key: k for k, future in enumerate(futures)}
            out: list = [None] * len(futures)
            try:
                for future, result in as_completed(futures, with_results=True):
                    out[index[future.key]] = result
                    if on_result is not None:
                        on_result(index[future.key], result)
            except BaseException:
                client.cancel(futures)
                raise
            return out
        yield on_dask
