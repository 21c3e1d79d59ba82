"""Worker processes that fail fast (lipsync.workers): a worker that raises or dies fails its caller."""

import pytest

import workers_tasks as tasks
from lipsync.errors import InputError
from lipsync.workers import WorkerError, WorkerPool, process_map, run_in_process


def test_results_come_in_order():
    assert process_map(tasks.square, [(x,) for x in range(9)], 2) == [x * x for x in range(9)]
    assert process_map(tasks.square, [], 2) == []


def test_a_raising_worker_raises_its_exception_in_the_caller():
    with pytest.raises(InputError, match="item-3.npz: cannot use this one") as info:
        process_map(tasks.fail_on, [(x, 3) for x in range(6)], 2, describe=lambda i: f"on clip {i}")
    assert any("on clip 3" in note and "Traceback" in note for note in info.value.__notes__)


def test_a_dying_worker_fails_the_caller_naming_signal_and_item():
    with pytest.raises(WorkerError, match=r"died \(killed by signal SIGKILL\) while mapping clip 2"):
        process_map(tasks.die_on, [(x, 2) for x in range(5)], 2, describe=lambda i: f"while mapping clip {i}")


def test_a_worker_exiting_with_a_message_passes_it_on():
    # the benchmark that hung: its worker printed this and exited, the parent waited forever
    with pytest.raises(SystemExit, match="no frame NPZ files in results/frames"):
        run_in_process(tasks.exit_with, "no frame NPZ files in results/frames")


def test_an_exception_that_cannot_be_pickled_becomes_a_worker_error():
    with pytest.raises(WorkerError, match="Unpicklable: 1-2"):
        run_in_process(tasks.raise_unpicklable)


def test_a_failing_initializer_fails_the_caller():
    with pytest.raises(RuntimeError, match="no MeshIK for this character"):
        process_map(tasks.square, [(1,), (2,)], 2, initializer=tasks.failing_init)


def test_a_pool_serves_several_maps_and_closes_after_a_failure():
    with WorkerPool(2) as pool:
        assert pool.map(tasks.square, [(2,), (3,)]) == [4, 9]
        assert pool.map(tasks.square, [(4,)]) == [16]
        with pytest.raises(InputError):
            pool.map(tasks.fail_on, [(1, 1)])
        with pytest.raises(WorkerError, match="closed"):
            pool.map(tasks.square, [(1,)])
