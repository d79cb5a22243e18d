"""A second thread beside the processing: items produced ahead of it, or consumed behind it.

:func:`ahead` runs an iterator (reading, decompressing and decoding a file) in a thread that
stays at most ``depth`` items ahead of the consumer; :class:`Behind` hands items (derived blocks
to serialise, compress and write) to a thread that stays at most ``depth`` items behind the
producer. Both queues are bounded, so memory does not grow with the file. The items, and their
order, are those of the one-thread loop; only the time they are worked on overlaps.

An exception in the thread is raised in the caller, the same exception object (its message
names the file, topic or byte offset as before); an exception in the caller (an error
downstream, Ctrl-C) stops the thread and waits for it, so no thread outlives the call.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Iterable, Iterator
from types import TracebackType
from typing import Generic, TypeVar

T = TypeVar("T")

#: How often a thread blocked on a full or empty queue looks whether it was told to stop, s.
POLL_S = 0.05
_DONE = object()  # the end of the items


class _Failure:
    """An exception raised in the thread, handed to the other side through the queue."""

    __slots__ = ("exc",)

    def __init__(self, exc: BaseException) -> None:
        self.exc = exc


def _put(q: queue.Queue, item: object, stop: threading.Event) -> bool:
    """Put ``item`` into ``q``, waiting while it is full; False when told to ``stop`` first."""
    while not stop.is_set():
        try:
            q.put(item, timeout=POLL_S)
            return True
        except queue.Full:
            continue
    return False


def ahead(items: Iterable[T], depth: int = 2, *, name: str = "crankpress-ahead") -> Iterator[T]:
    """The items of ``items``, in order, produced in a thread up to ``depth`` items ahead.

    Parameters
    ----------
    items : iterable
        Iterated in the thread only (closed there when the consumer stops early).
    depth : int
        Items waiting in the queue at most (the thread holds one more while it waits).
    name : str
        The thread's name.

    Raises
    ------
    BaseException
        What iterating ``items`` raised, when the consumer reaches that point.
    """
    if depth < 1:
        raise ValueError(f"ahead: depth {depth}; give at least 1")
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    source = iter(items)

    def produce() -> None:
        try:
            for item in source:
                if not _put(q, item, stop):
                    return
        except BaseException as exc:  # handed to the consumer, raised there
            _put(q, _Failure(exc), stop)
            return
        finally:
            close = getattr(source, "close", None)
            if close is not None:
                close()
        _put(q, _DONE, stop)

    thread = threading.Thread(target=produce, name=name, daemon=True)
    thread.start()
    try:
        while True:
            item = q.get()
            if item is _DONE:
                return
            if isinstance(item, _Failure):
                raise item.exc
            yield item
    finally:
        stop.set()
        thread.join()


class Behind(Generic[T]):
    """Call ``consume(item)`` in a thread for every item :meth:`put`, in order, at most ``depth`` behind.

    Use as a context manager: a clean exit waits for every item to be consumed (:meth:`close`);
    an exit by an exception drops the items still waiting and stops the thread (:meth:`cancel`).

    Parameters
    ----------
    consume : callable
        Called in the thread only.
    depth : int
        Items waiting in the queue at most.
    name : str
        The thread's name.
    """

    def __init__(self, consume: Callable[[T], object], depth: int = 64, *, name: str = "crankpress-behind") -> None:
        if depth < 1:
            raise ValueError(f"Behind: depth {depth}; give at least 1")
        self._consume = consume
        self._queue: queue.Queue = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._failure: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                item = self._queue.get(timeout=POLL_S)
            except queue.Empty:
                continue
            if item is _DONE:
                return
            try:
                self._consume(item)
            except BaseException as exc:  # raised in the producer by its next put or close
                self._failure = exc
                self._stop.set()
                return

    def _raise_failure(self) -> None:
        if self._failure is not None:
            raise self._failure

    def put(self, item: T) -> None:
        """Hand ``item`` on (waiting while the queue is full).

        Raises
        ------
        BaseException
            What ``consume`` raised on an earlier item.
        """
        self._raise_failure()
        if not _put(self._queue, item, self._stop):
            self._raise_failure()
            raise RuntimeError(f"{self._thread.name}: put after the thread stopped")

    def close(self) -> None:
        """Wait until every item put is consumed.

        Raises
        ------
        BaseException
            What ``consume`` raised.
        """
        if self._thread.is_alive():
            try:
                _put(self._queue, _DONE, self._stop)
                self._thread.join()
            except BaseException:  # Ctrl-C while waiting: the thread stops before the caller cleans up
                self.cancel()
                raise
        self._raise_failure()

    def cancel(self) -> None:
        """Stop the thread without consuming the items still waiting, and wait for it."""
        self._stop.set()
        self._thread.join()

    def __enter__(self) -> Behind[T]:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is None:
            self.close()
        else:
            self.cancel()
