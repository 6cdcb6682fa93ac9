"""
The parallel engine of a sweep: Dask (``dask.distributed``). A local cluster of one worker
process per core by default, or the cluster of a scheduler given by address; each task is
submitted once and Dask reruns it on another worker when its worker dies (a row's
``attempts`` says so). ``serial`` runs the same tasks one after the other in this process.
"""

from __future__ import annotations

from contextlib import contextmanager
import os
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
    cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                           processes=True, dashboard_address=':0')
    client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


def failed_row(spec: dict, reason: str) -> dict:
    return {'key': spec['key'], 'status': 'failed', 'reason': reason, 'metrics': {},
            'checks': {}, 'attempts': 0, 'worker': ''}


def run_on_dask(client, specs: list[dict], on_row: Callable[[dict], None]) -> None:
    """Submit every task; ``on_row`` gets each row as its task finishes."""
    from distributed import as_completed

    futures = {client.submit(run_task, spec, key=f'de-sweep-{spec["key"]}', pure=False): spec
               for spec in specs}
    try:
        for future in as_completed(futures):
            spec = futures[future]
            try:
                on_row(future.result())
            except Exception as err:  # noqa: BLE001 - a task's failure is its row, not the end
                on_row(failed_row(spec, f'{type(err).__name__}: {err}'))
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
