"""One way to run independent tasks in parallel: fork-based worker processes or a dask cluster.

Used by the plane design's multi-start (:mod:`p2popt.problems.plane`) and by batch dataset
generation (:mod:`p2popt.batch`). Workers run one thread each: the fork workers limit the
native thread pools that are already loaded (OpenBLAS, OpenMP, through ``threadpoolctl``) in their
initializer, since the ``*_NUM_THREADS`` environment variables only act on libraries loaded after
they are set, and dask workers are started with ``threads_per_worker=1``.

:func:`fork_map` runs ``func(state, item)`` over items in ``workers`` forked processes that inherit
``state`` (a built NLP, say: nothing is pickled but the items and results); results arrive as they
finish (unordered) with the item they belong to. :func:`worker_pool` is a ``concurrent.futures`` pool of
such workers for callers that schedule their own tasks (the batch's chunks of starts). :class:`Background`
runs one call in a forked process beside them (the batch's compiles).
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import signal
import sys
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from typing import Any

from p2popt.errors import BadInputError

__all__ = [
    "BACKENDS",
    "Background",
    "can_fork",
    "check_backend",
    "dask_client",
    "deferred_interrupt",
    "fork_each",
    "fork_map",
    "limit_threads",
    "send_message",
    "worker_pool",
]

#: Parallel backends.
BACKENDS = ("processes", "dask")

_STATE: dict[str, Any] = {}


def check_backend(backend: str, workers: int) -> None:
    """Raise :class:`BadInputError` for an unknown backend or fewer than one worker."""
    if backend not in BACKENDS:
        raise BadInputError(f"backend must be one of {', '.join(BACKENDS)}, not {backend!r}")
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise BadInputError(f"workers must be an integer >= 1, got {workers!r}")


def can_fork() -> bool:
    """Whether worker processes are forked here (they then inherit the parent's memory): on Linux.
    Elsewhere the platform's default start method (macOS offers fork, but system libraries there are
    not fork-safe, hence Python's spawn default).
    """
    return sys.platform.startswith("linux") and "fork" in mp.get_all_start_methods()


def limit_threads(n: int = 1) -> Any:
    """Limit the native thread pools already loaded in this process (BLAS, OpenMP) to ``n`` threads; returns
    threadpoolctl's limiter, which as a context manager restores the earlier limits on exit
    (``with limit_threads(1): ...``; forked workers started inside it inherit the limit).
    """
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=n)


def _worker_init(limit: bool = True) -> None:
    """Initializer of :func:`worker_pool`'s workers: Ctrl-C stops the parent, one thread each (``limit``:
    set here; else inherited).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if limit:
        limit_threads(1)


def worker_pool(workers: int, inherit_threads: bool = False) -> ProcessPoolExecutor:
    """A ``concurrent.futures`` pool of ``workers`` processes that ignore Ctrl-C (the parent decides what
    an interrupt means) and run one native thread each; forked where :func:`can_fork` (they inherit
    what the parent loaded and built), else the platform's default start method. Use it as a context
    manager. ``inherit_threads``: the caller runs one native thread already (``threadpool_limits(1)``),
    which forked workers inherit, so they do not set it again (~30 ms of CPU each); ignored where workers
    are not forked.
    """
    fork = can_fork()
    ctx = mp.get_context("fork") if fork else None
    limit = not (inherit_threads and fork)
    return ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init, initargs=(limit,))


def _background_main(conn: Any, func: Callable, args: tuple) -> None:
    """Body of a :class:`Background` process: ``func(*args)`` sent back as ``(True, value)``, or
    ``(False, message)`` when it raised; SIGTERM ends it by ``SystemExit`` (so ``finally`` blocks and
    context managers run: a subprocess it waits for is killed, temporary files are removed).
    """
    import traceback

    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def stop(signum, frame):
        raise SystemExit(1)

    signal.signal(signal.SIGTERM, stop)
    limit_threads(1)
    try:
        out = (True, func(*args))
    except Exception:  # noqa: BLE001 - reported to the parent
        out = (False, traceback.format_exc().strip().splitlines()[-1])
    conn.send(out)
    conn.close()


class Background:
    """``func(*args)`` in one forked process (it inherits this process's memory), at the same priority:
    :meth:`done` says whether it has ended, :meth:`result` waits for its value, :meth:`stop` ends it
    early. The process ignores Ctrl-C (its owner decides what an interrupt means).

    Raises:
        BadInputError: this platform cannot fork.
    """

    def __init__(self, func: Callable, *args: Any) -> None:
        if "fork" not in mp.get_all_start_methods():
            raise BadInputError("a background process needs the fork start method (Linux/macOS)")
        ctx = mp.get_context("fork")
        self._recv, send = ctx.Pipe(duplex=False)
        self._process = ctx.Process(target=_background_main, args=(send, func, args), daemon=True)
        self._process.start()
        send.close()
        self._out: tuple[bool, Any] | None = None

    def done(self) -> bool:
        """Whether the call has ended (returned, raised or was stopped)."""
        return self._out is not None or self._recv.poll() or not self._process.is_alive()

    def result(self) -> Any:
        """The call's value, waiting for it.

        Raises:
            RuntimeError: the call raised (its message), or the process died or was stopped.
        """
        if self._out is None:
            try:
                self._out = self._recv.recv()
            except EOFError:
                self._out = (False, f"the background process ended without a result (exit code "
                                    f"{self._process.exitcode})")
            self._process.join()
        ok, value = self._out
        if not ok:
            raise RuntimeError(value)
        return value

    def stop(self) -> None:
        """End the process (SIGTERM, then SIGKILL after 5 s) if it still runs, and reap it."""
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(5.0)
            if self._process.is_alive():
                self._process.kill()
        self._process.join()
        if self._out is None:
            self._out = (False, "stopped")
        self._recv.close()


@contextmanager
def deferred_interrupt() -> Iterator[list[int]]:
    """Within the block a Ctrl-C (SIGINT) is recorded instead of raising ``KeyboardInterrupt``: yields a
    list that is non-empty once one arrived. For a loop whose bookkeeping must never be cut between two
    statements (a finished task taken off the running set but not yet recorded): it checks the list
    where stopping is safe. The previous handler is restored on exit. Outside the main thread (no
    signal handlers there), or when SIGINT is ignored or handled by someone else, nothing changes.
    """
    asked: list[int] = []
    if threading.current_thread() is not threading.main_thread() or (
        signal.getsignal(signal.SIGINT) is not signal.default_int_handler
    ):
        yield asked
        return
    signal.signal(signal.SIGINT, lambda signum, frame: asked.append(signum))
    try:
        yield asked
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def _init(func: Callable, state: Any, ignore_sigint: bool) -> None:
    if ignore_sigint:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    limit_threads(1)
    _STATE["func"], _STATE["state"] = func, state


def _call(item: Any) -> tuple[Any, Any]:
    return item, _STATE["func"](_STATE["state"], item)


def fork_map(
    func: Callable[[Any, Any], Any],
    state: Any,
    items: Iterable[Any],
    workers: int,
    ignore_sigint: bool = False,
) -> Iterator[tuple[Any, Any]]:
    """``(item, func(state, item))`` for every item, computed in ``workers`` forked processes.

    Args:
        func: a module-level function (it is looked up in the forked children).
        state: inherited by the children at fork time (not pickled).
        items: the work items (pickled to the children).
        workers: processes.
        ignore_sigint: children ignore Ctrl-C (the parent decides what an interrupt means).

    Raises:
        BadInputError: this platform cannot fork.
    """
    if "fork" not in mp.get_all_start_methods():
        raise BadInputError("the 'processes' backend needs the fork start method (Linux/macOS); use workers=1")
    items = list(items)
    ctx = mp.get_context("fork")
    with ctx.Pool(min(workers, max(len(items), 1)), initializer=_init, initargs=(func, state, ignore_sigint)) as pool:
        yield from pool.imap_unordered(_call, items)


def send_message(fd: int, message: Any) -> None:
    """Write ``message`` to the pipe ``fd`` as one record: its pickle's length (8 bytes, little-endian
    unsigned) then the pickle, written whole (``os.write`` may take a part of it at a time). An empty record
    (a length of 0) is what a reader takes for "no message": send that as ``struct.pack("<Q", 0)``.
    """
    import os
    import pickle
    import struct

    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    view = memoryview(struct.pack("<Q", len(data)) + data)
    while view:
        view = view[os.write(fd, view):]


def fork_each(
    func: Callable[[Any, Any], Any],
    state: Any,
    items: Iterable[Any],
    workers: int,
    meanwhile: Callable[[], Any] | None = None,
) -> Iterator[tuple[Any, Any]]:
    """:func:`fork_map` for a few short tasks: the children are forked directly (``os.fork``), take the
    item indices from one pipe (each 4-byte record is read whole by one child) and send their results
    back pickled through a pipe each, so there is no pool to start and stop (a ``multiprocessing`` pool
    adds ~0.1 s of wall time per map, as much as a solve's 16 starts take on two workers). Children
    ignore Ctrl-C and run one native thread; ``meanwhile()`` runs here once they are forked. Results
    arrive unordered, as ``(item, func(state, item))``.

    Raises:
        BadInputError: this platform cannot fork.
        RuntimeError: a task raised in a child (its traceback's last line), or a child died.
    """
    import os
    import pickle
    import selectors
    import struct
    import traceback

    if "fork" not in mp.get_all_start_methods():
        raise BadInputError("forked workers need the fork start method (Linux/macOS); use workers=1")
    items = list(items)
    n = min(int(workers), len(items))
    queue_r, queue_w = os.pipe()
    children: dict[int, int] = {}  # result pipe's read end -> child pid
    finished = False
    try:
        for _ in range(n):
            res_r, res_w = os.pipe()
            pid = os.fork()
            if pid == 0:  # the child: take indices until the queue is empty, send each result
                code = 0
                try:
                    os.close(queue_w)
                    os.close(res_r)
                    for fd in children:
                        os.close(fd)
                    signal.signal(signal.SIGINT, signal.SIG_IGN)
                    limit_threads(1)
                    while len(rec := os.read(queue_r, 4)) == 4:
                        (i,) = struct.unpack("<I", rec)
                        try:
                            out = (i, True, func(state, items[i]))
                        except Exception:  # noqa: BLE001 - reported to the parent, which raises
                            out = (i, False, traceback.format_exc().strip().splitlines()[-1])
                        send_message(res_w, out)
                except BaseException:  # noqa: BLE001 - a child never returns into the parent's code
                    code = 1
                finally:
                    os._exit(code)
            os.close(res_w)
            children[res_r] = pid
        for i in range(len(items)):
            os.write(queue_w, struct.pack("<I", i))  # 4 bytes: atomic, read whole by one child
        os.close(queue_w)
        queue_w = -1
        os.close(queue_r)
        queue_r = -1
        if meanwhile is not None:
            meanwhile()
        got = 0
        buffers = {fd: bytearray() for fd in children}
        with selectors.DefaultSelector() as sel:
            for fd in children:
                sel.register(fd, selectors.EVENT_READ)
            while sel.get_map():
                for key, _ in sel.select():
                    chunk = os.read(key.fd, 1 << 16)
                    if not chunk:
                        sel.unregister(key.fd)
                        continue
                    buf = buffers[key.fd]
                    buf += chunk
                    while len(buf) >= 8 and len(buf) >= 8 + (size := struct.unpack("<Q", buf[:8])[0]):
                        i, ok, value = pickle.loads(bytes(buf[8:8 + size]))
                        del buf[:8 + size]
                        if not ok:
                            raise RuntimeError(f"a worker process failed: {value}")
                        got += 1
                        yield items[i], value
        finished = True  # every child closed its pipe: they are exiting
        if got < len(items):
            raise RuntimeError(f"a worker process died ({len(items) - got} of {len(items)} tasks without a result)")
    finally:
        for fd in (queue_r, queue_w):
            if fd >= 0:
                os.close(fd)
        for fd, pid in children.items():
            if not finished:  # an error or an interrupt here, or the caller stopped early
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
            os.close(fd)
            os.waitpid(pid, 0)


@contextmanager
def dask_client(workers: int, scheduler: str | None = None) -> Iterator[Any]:
    """A ``dask.distributed`` client (context manager): on ``scheduler`` when given, else on a local
    cluster of ``workers`` single-threaded processes, closed on exit.

    Raises:
        BadInputError: dask.distributed is not installed.
    """
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:  # pragma: no cover - optional dependency
        raise BadInputError("backend 'dask' needs dask[distributed]: pip install 'p2popt[dist]'") from exc
    if scheduler:
        client, cluster = Client(scheduler), None
    else:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
