"""Work spread over spawned worker processes that neither a dead worker nor a Ctrl-C can hang.

:func:`run_in_processes` is the one implementation: dataset generation (``generate
--workers``) and ``reproduce --workers`` both run their tasks through it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["run_in_processes"]


def _worker_loop(conn: Any, fn: Callable[[Any], Any]) -> None:
    """A worker: run ``fn`` on the tasks its pipe sends until it sends None."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    while (item := conn.recv()) is not None:
        index, task = item
        try:
            reply = (index, fn(task), None)
        except Exception as exc:  # sent back whole, with the worker's traceback
            import traceback

            reply = (index, None, (exc, traceback.format_exc()))
        try:
            conn.send(reply)
        except Exception:  # an exception that does not pickle: its text
            conn.send((index, None, (RuntimeError(repr(reply[2][0])), reply[2][1])))


def run_in_processes(
    fn: Callable[[Any], Any],
    tasks: Sequence[Any],
    workers: int,
    *,
    on_done: Callable[[int, Any], None] | None = None,
    what: str = "worker",
    item: str = "task",
    flag: str = "--workers",
) -> list:
    """``[fn(task) for task in tasks]`` in ``workers`` spawned processes, in task order.

    ``fn`` must be a top-level function (it is pickled); ``on_done(index, result)`` is called
    in the parent as each task ends. An exception in ``fn`` is raised here as itself, caused
    by the worker's traceback. ``what``, ``item`` and ``flag`` name the worker, a task and the
    option that sets the number of workers in the error a dead worker gives.

    Each worker has its own pipe, whose other end only it holds: a worker that dies (killed,
    out of memory), even half-way through sending a result, gives end-of-file at once, not the
    hang of a shared result queue (``ProcessPoolExecutor`` blocks forever then).

    Cancellation: a terminal's Ctrl-C reaches the whole process group. The workers never act
    on it (SIGINT is blocked while they are spawned, so they inherit the block, and they
    ignore it); the parent's KeyboardInterrupt, or any failure, terminates them at once
    instead of waiting for the tasks in flight, so nothing is left running.
    """
    import multiprocessing as mp
    import signal
    from multiprocessing.connection import wait

    ctx = mp.get_context("spawn")  # spawn: no inherited state (threads, open files)
    results: list[Any] = [None] * len(tasks)
    todo = list(range(len(tasks)))[::-1]  # popped from the end: task order
    procs: dict[Any, Any] = {}  # pipe -> process
    masked = hasattr(signal, "pthread_sigmask")
    try:
        old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT}) if masked else None
        try:
            for _ in range(min(workers, len(tasks))):
                conn, child = ctx.Pipe()
                proc = ctx.Process(target=_worker_loop, args=(child, fn), daemon=True)
                proc.start()
                child.close()  # the worker holds the only other end
                procs[conn] = proc
        finally:
            if masked:
                signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)  # a held Ctrl-C lands now
        busy = {}
        for conn in procs:
            i = todo.pop()
            conn.send((i, tasks[i]))
            busy[conn] = i
        while busy:
            for conn in wait(list(busy)):
                try:
                    index, result, error = conn.recv()
                except (EOFError, OSError) as exc:
                    procs[conn].join(timeout=1.0)
                    code = procs[conn].exitcode
                    how = f"killed by signal {-code}" if code and code < 0 else f"exit code {code}"
                    raise ChildProcessError(
                        f"a {what} died ({how}) in {item} {busy[conn]}; if it was killed for "
                        f"memory, use fewer {flag}"
                    ) from exc
                if error is not None:
                    exc, remote = error
                    raise exc from RuntimeError(f"in the {what}:\n{remote}")
                results[index] = result
                if on_done is not None:
                    on_done(index, result)
                if todo:
                    i = todo.pop()
                    conn.send((i, tasks[i]))
                    busy[conn] = i
                else:
                    conn.send(None)
                    del busy[conn]
    except BaseException:
        _stop_workers(procs.values())
        raise
    finally:
        for conn in procs:
            conn.close()
    for proc in procs.values():
        proc.join()
    return results


def _stop_workers(procs: Any) -> None:
    """Terminate worker processes now and wait until they are gone (a second Ctrl-C
    meanwhile is ignored: the cleanup takes well under a second)."""
    import signal
    import threading

    # signal handlers can only be set from the main thread
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        for proc in procs:
            if proc.is_alive():
                proc.terminate()
        for proc in procs:
            proc.join(timeout=5.0)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=5.0)
    finally:
        if main:
            signal.signal(signal.SIGINT, previous)
