"""Work beside this process in a forked child (`keyshapes/method/cores.py`): its value comes back, whatever goes
wrong in it is done again here, and a child left behind by an error in the parent is stopped."""

import os
import signal

import numpy as np
import pytest

from rgbd_retarget.keyshapes.method.cores import Beside, zeros


def test_the_value_is_made_in_another_process_and_comes_back_whole():
    parent = os.getpid()
    with Beside(lambda: (os.getpid(), np.arange(1_000_000.0))) as child:  # 8 MB: more than a pipe holds
        pid, values = child.result()
    assert pid != parent
    np.testing.assert_array_equal(values, np.arange(1_000_000.0))


def test_what_a_child_writes_in_shared_memory_the_parent_sees():
    shared, private = zeros((3, 1000), shared=True), zeros((3, 1000), shared=False)

    def write():
        shared[:] = private[:] = np.arange(3000.0).reshape(3, 1000)

    with Beside(write) as child:
        child.result()
    np.testing.assert_array_equal(shared, np.arange(3000.0).reshape(3, 1000))
    assert not private.any()  # the child's copy of ordinary memory is its own


def test_an_error_in_the_child_is_raised_from_the_parents_own_run():
    parent = os.getpid()
    runs = []

    def fails():
        runs.append(os.getpid())  # the child's append stays in the child
        raise ValueError(f"failed in {os.getpid()}")

    with pytest.raises(ValueError, match=f"failed in {parent}"):
        with Beside(fails) as child:
            child.result()
    assert runs == [parent]


def test_a_child_killed_on_the_way_leaves_the_work_to_the_parent():
    parent = os.getpid()

    def dies_in_the_child():
        if os.getpid() != parent:
            os.kill(os.getpid(), signal.SIGKILL)
        return "made here"

    with Beside(dies_in_the_child) as child:
        assert child.result() == "made here"


def test_leaving_the_block_early_stops_the_child():
    with pytest.raises(RuntimeError):
        with Beside(lambda: signal.pause()) as child:
            pid = child._pid
            raise RuntimeError("the parent's own share failed")
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # reaped: no such child any more


def test_without_a_fork_the_value_is_made_when_asked_for():
    parent = os.getpid()
    with Beside(os.getpid, fork=False) as here:
        assert here.result() == parent


def test_work_spread_over_runs_comes_back_in_order_from_as_many_processes():
    from rgbd_retarget.keyshapes.method.cores import runs, spread

    shares = runs(10, 3)
    assert [list(r) for r in shares] == [[0, 1, 2, 3], [4, 5, 6], [7, 8, 9]]
    assert [list(r) for r in runs(2, 8)] == [[0], [1]]
    values = spread(lambda run: (os.getpid(), [i * i for i in run]), shares)
    assert [v for _, part in values for v in part] == [i * i for i in range(10)]
    assert len({pid for pid, _ in values}) == 3 and values[0][0] == os.getpid()
    assert spread(lambda run: 1 / 0, []) == []
