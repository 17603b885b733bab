"""Items prepared ahead in one background thread, handed over in the order they were drawn.

:class:`~dipole_trl.data.DemonstrationBuffer` prefetches its batches with it, each batch
with the sampler's state after it, so that the state of the stream is that of the batches
returned, not of those queued. Why not TorchRL's own ``prefetch``: its threads race for
the sampler (the order is kept only with one) and leave it ahead of the batches the
queued ones return, so that a checkpoint of the sampler would skip them on resume.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from typing import Any

__all__ = ["Prefetcher"]


class Prefetcher:
    """Calls ``draw`` again and again in one daemon thread, ``ahead`` items in advance.

    Args:
        draw: returns the next item. An exception it raises is handed over in its place:
            :meth:`get` raises it (and stops the thread), and nothing is drawn after it.
        ahead: items kept ready (the size of the queue).

    Keyword Args:
        name: the thread's name.

    Examples:
        >>> from itertools import count
        >>> numbers = count()
        >>> p = Prefetcher(lambda: next(numbers), 2)
        >>> [p.get() for _ in range(3)]
        [0, 1, 2]
        >>> p.stop()
    """

    def __init__(self, draw: Callable[[], Any], ahead: int, *, name: str = "prefetch") -> None:
        self._queue: queue.Queue = queue.Queue(maxsize=ahead)
        self._stop = threading.Event()
        self.stopped = False
        self._thread = threading.Thread(
            target=self._produce, args=(draw, self._queue, self._stop), daemon=True, name=name
        )
        self._thread.start()

    @staticmethod
    def _produce(draw: Callable[[], Any], out: queue.Queue, stop: threading.Event) -> None:
        """The thread: item after item, until stopped or after the first error."""
        while not stop.is_set():
            try:
                item = draw()
            except BaseException as err:  # handed to the consumer, raised there
                item = err
            while not stop.is_set():
                try:
                    out.put(item, timeout=0.1)
                    break
                except queue.Full:
                    continue
            if isinstance(item, BaseException):
                return

    @property
    def full(self) -> bool:
        """Whether ``ahead`` items are ready (the thread waits until one is taken)."""
        return self._queue.full()

    def get(self) -> Any:
        """The next item (waits for it); raises the error ``draw`` raised in its place."""
        item = self._queue.get()
        if isinstance(item, BaseException):
            self.stop()
            raise item
        return item

    def stop(self) -> None:
        """Stops the thread and waits for it (the items still queued are dropped)."""
        self._stop.set()
        self._thread.join()
        self.stopped = True
