"""Work in child processes that fails fast: a worker that raises or dies fails its caller.

:class:`WorkerPool` keeps ``n_jobs`` fresh (spawned) processes for several maps;
:func:`process_imap` / :func:`process_map` run a function over many items in a pool of their
own; :func:`run_in_process` runs one call in a process of its own. If a worker raises, the caller gets the same
exception (its traceback from the worker added as a note; an exception that cannot be
pickled becomes a :class:`WorkerError` with its type and message). If a worker dies
without a word (killed by a signal, out of memory, a crash in native code, ``os._exit``),
the caller gets a :class:`WorkerError` saying so, with the exit code or signal and what the
worker was doing. Either way the other workers are stopped at once: nothing waits forever
on a worker that is gone.

Processes are spawned, not forked: callers hold numba/OpenMP threads, mediapipe and
espeak-ng state, none of which survives a fork. ``fn`` and ``initializer`` must be
importable module-level functions, their arguments picklable.
"""

import multiprocessing
import pickle
import signal
import traceback
from multiprocessing.connection import wait


class WorkerError(RuntimeError):
    """A worker process died, or raised an exception that could not be sent back."""


def _describe_exit(code):
    if code is not None and code < 0:
        try:
            return f"killed by signal {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def _error_payload(exc):
    text = "".join(traceback.format_exception(exc))
    try:
        blob = pickle.dumps(exc)
        pickle.loads(blob)
    except Exception:  # noqa: BLE001 - anything that does not survive the trip
        blob = None
    return blob, f"{type(exc).__name__}: {exc}", text


def _worker(conn, initializer, initargs):
    try:
        if initializer is not None:
            initializer(*initargs)
    except BaseException as exc:  # noqa: BLE001 - reported to the parent
        conn.send(("error", None, _error_payload(exc)))
        return
    while True:
        try:
            task = conn.recv()
        except EOFError:  # the parent has gone
            return
        if task is None:
            return
        fn, index, args = task
        try:
            result = fn(*args)
        except BaseException as exc:  # noqa: BLE001 - reported to the parent
            conn.send(("error", index, _error_payload(exc)))
            return
        conn.send(("ok", index, result))


def _raise_remote(payload, what):
    blob, summary, text = payload
    if blob is not None:
        exc = pickle.loads(blob)
        exc.add_note(f"(raised in a worker process {what}; its traceback:)\n{text.rstrip()}")
        raise exc
    raise WorkerError(f"a worker process failed {what}: {summary}\n{text.rstrip()}")


class WorkerPool:
    """``n_jobs`` spawned worker processes, kept for several :meth:`imap` calls.

    Use as a context manager; leaving it (or any failure) stops the workers. After a
    worker has failed the pool is closed.

    Parameters
    ----------
    n_jobs : int
    initializer : callable, optional
        Run once in each worker before its first item, with ``initargs``.
    """

    def __init__(self, n_jobs, initializer=None, initargs=()):
        ctx = multiprocessing.get_context("spawn")
        self._workers = []  # [process, connection]
        try:
            for _ in range(max(1, int(n_jobs))):
                parent, child = ctx.Pipe()
                proc = ctx.Process(target=_worker, args=(child, initializer, tuple(initargs)))
                proc.start()
                child.close()
                self._workers.append((proc, parent))
        except BaseException:
            self.close()
            raise

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        """Stop the workers (those still busy are killed after 5 s)."""
        workers, self._workers = self._workers, []
        for _, conn in workers:
            try:
                conn.send(None)
            except (OSError, ValueError):
                pass
        for proc, conn in workers:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.kill()
                proc.join()
            conn.close()

    def imap(self, fn, items, describe=None):
        """Yield ``fn(*item)`` for each item, in order, computed by the workers.

        Parameters
        ----------
        fn : callable
            Module-level function.
        items : sequence of tuple
            The arguments of each call.
        describe : callable, optional
            ``describe(index)`` -> what a worker does for item ``index`` (for messages);
            default ``"on item <index>"``.

        Raises
        ------
        Exception
            What a worker raised, re-raised here.
        WorkerError
            A worker died (message: exit code or signal, and the item).
        """
        items = list(items)
        describe = describe or (lambda index: f"on item {index}")
        if not self._workers and items:
            raise WorkerError("the worker pool is closed")
        try:
            yield from self._imap(fn, items, describe)
        except BaseException:
            self.close()
            raise

    def _imap(self, fn, items, describe):
        todo = iter(range(len(items)))
        current = {}  # worker -> index of the item it works on
        results, next_out = {}, 0

        def assign(worker):
            index = next(todo, None)
            if index is None:
                current.pop(worker, None)
            else:
                current[worker] = index
                worker[1].send((fn, index, items[index]))

        for worker in self._workers:
            assign(worker)
        while next_out < len(items):
            wait([w[1] for w in current] + [w[0].sentinel for w in current])
            for worker, index in list(current.items()):
                proc, conn = worker
                message = None
                if conn.poll():
                    try:
                        message = conn.recv()
                    except (EOFError, OSError):
                        message = None
                if message is None:
                    if proc.is_alive():
                        continue
                    proc.join()
                    raise WorkerError(
                        f"a worker process died ({_describe_exit(proc.exitcode)}) {describe(index)}; "
                        "its own messages, if any, are above"
                    )
                status, done, payload = message
                if status == "error":
                    _raise_remote(payload, describe(index if done is None else done))
                results[done] = payload
                assign(worker)
            while next_out in results:
                yield results.pop(next_out)
                next_out += 1

    def map(self, fn, items, describe=None):
        """``list(self.imap(...))``."""
        return list(self.imap(fn, items, describe))


def process_imap(fn, items, n_jobs, initializer=None, initargs=(), describe=None):
    """Yield ``fn(*item)`` for each item, in order, from a :class:`WorkerPool` of its own
    (at most one worker per item), stopped when the last result is out or on failure."""
    items = list(items)
    if not items:
        return
    with WorkerPool(min(int(n_jobs), len(items)), initializer, initargs) as pool:
        yield from pool.imap(fn, items, describe)


def process_map(fn, items, n_jobs, initializer=None, initargs=(), describe=None):
    """``list(process_imap(...))``: all results, in order (see :func:`process_imap`)."""
    return list(process_imap(fn, items, n_jobs, initializer=initializer, initargs=initargs, describe=describe))


def run_in_process(fn, *args, what="a worker process"):
    """``fn(*args)`` in a fresh process (its own memory high-water mark, nothing shared).

    Raises what ``fn`` raised, or :class:`WorkerError` if the process died.
    """
    return process_map(fn, [args], 1, describe=lambda _: f"({what})")[0]
