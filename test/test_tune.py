"""
``de_tune --jobs N``: the kp x ki grid cut into sub-grids that keep the largest part smallest,
run on a local Dask cluster, gives the serial sweep's errors and best point to the last bit.
"""

from de_bringup.replica.tube_tune import KI_GRID
from de_bringup.replica.tube_tune import KP_GRID
from de_bringup.replica.tube_tune import sweep
from de_bringup.tools import de_tune


def test_the_grid_is_cut_along_the_axis_that_leaves_the_largest_part_smallest():
    def shape(jobs):
        return [(len(kp), len(ki)) for kp, ki in de_tune.parts(KP_GRID, KI_GRID, jobs)]

    assert shape(1) == [(5, 4)]
    assert shape(2) == [(5, 2), (5, 2)]  # 10 points each, against 12 + 8 cut along kp
    assert shape(3) == [(2, 4), (2, 4), (1, 4)]
    assert shape(8) == [(1, 4)] * 5  # no more parts than an axis has values
    for jobs in (1, 2, 3, 4, 7):  # every point once
        points = [(kp, ki) for kps, kis in de_tune.parts(KP_GRID, KI_GRID, jobs)
                  for kp in kps for ki in kis]
        assert sorted(points) == sorted((kp, ki) for kp in KP_GRID for ki in KI_GRID)


def test_two_workers_give_the_serial_sweep_to_the_last_bit():
    kp, ki = (1.0e6, 2.0e6), (5.0e6,)
    serial = sweep(kp, ki)
    lines = []
    on_dask = de_tune.parallel_sweep(kp, ki, 2, None, lines.append)
    assert on_dask == serial  # the same code on the same machine, each part calibrated alike
    assert sorted(lines) == sorted(f'kp {p:.3g} V/m, ki {i:.3g} V/(m s): '
                                   f'{serial.errors[(p, i)]:.3f} %' for p in kp for i in ki)
