"""A single-producer/single-consumer ring of fixed-size records in shared memory.

Layout of the shared block: a 256-byte header of ``uint64`` counters, then ``capacity`` records
of a numpy structured dtype. The producer (the control thread) owns ``HEAD`` and the drop
counters; the consumer (the publisher process) owns ``TAIL`` and its statistics; the two sets sit
on separate 64-byte cache lines. The producer writes a slot, then advances ``HEAD``; the consumer
reads slots below ``HEAD``, then advances ``TAIL``. Nothing locks.

Memory order: on x86-64 (total store order) the slot stores are visible before the ``HEAD``
store. On weakly ordered CPUs (aarch64) they need not be, so while running the consumer stays one
record behind ``HEAD`` (``lag=1``): a control loop sleeps (a system call, a full barrier) between
ticks, so record k is visible once ``HEAD`` shows record k+1. At shutdown the stop handshake is a
barrier and the consumer drains everything.
"""

from __future__ import annotations

import contextlib
from multiprocessing import shared_memory

import numpy as np

HEADER_BYTES = 256
# producer-written counters (cache line 0)
HEAD, DROPPED, QUEUE_DROPPED, STOP = 0, 1, 2, 3
# consumer-written counters (cache lines 1-2)
TAIL, COMMANDS, CONSUMED, PUBLISHED, RECORDED, REJECTED = 8, 16, 17, 18, 19, 20


class Ring:
    """Fixed-size records in a shared-memory block; see the module docstring for the protocol.

    Create it in the control process with :meth:`create`, attach in the publisher process with
    :meth:`attach`. ``counters`` is the ``uint64`` header (indices ``HEAD``, ``TAIL``...).
    """

    def __init__(self, shm: shared_memory.SharedMemory, dtype: np.dtype, capacity: int):
        self.shm = shm
        self.dtype = np.dtype(dtype)
        self.capacity = int(capacity)
        self.counters = np.ndarray((HEADER_BYTES // 8,), np.uint64, buffer=shm.buf)
        self.records = np.ndarray((self.capacity,), self.dtype, buffer=shm.buf, offset=HEADER_BYTES)
        self._head = int(self.counters[HEAD])
        self._tail = int(self.counters[TAIL])
        self._claimed = False
        self._slots: list[np.ndarray] = []
        self.dropped = 0

    @staticmethod
    def nbytes(dtype: np.dtype, capacity: int) -> int:
        """Size of the shared block for ``capacity`` records of ``dtype``, bytes."""
        return HEADER_BYTES + np.dtype(dtype).itemsize * int(capacity)

    @classmethod
    def create(cls, dtype: np.dtype, capacity: int) -> Ring:
        """A new zeroed ring (the producer's side); its name is ``ring.shm.name``."""
        shm = shared_memory.SharedMemory(create=True, size=cls.nbytes(dtype, capacity))
        shm.buf[:HEADER_BYTES] = bytes(HEADER_BYTES)
        ring = cls(shm, dtype, capacity)
        # one 0-d view per slot, made now so that claim() allocates nothing
        ring._slots = [ring.records[i, ...] for i in range(ring.capacity)]
        return ring

    @classmethod
    def attach(cls, name: str, dtype: np.dtype, capacity: int) -> Ring:
        """Attach to the ring ``name`` (the consumer's side); the creator unlinks it."""
        # A spawned child shares its parent's resource tracker, so the registration that
        # attaching makes (Python < 3.13) is the parent's own and goes with its unlink().
        return cls(shared_memory.SharedMemory(name=name), dtype, capacity)

    # ------------------------------------------------------------ producer (real-time)

    def claim(self) -> np.ndarray | None:
        """REAL-TIME. The next free slot as a writable 0-d record view, or None when full.

        A full ring counts a drop (``dropped`` and the shared ``DROPPED`` counter). The slot holds
        whatever an older record left in it: write every field. No allocation, no lock.
        """
        if self._head - int(self.counters[TAIL]) >= self.capacity:
            self.dropped += 1
            self.counters[DROPPED] = self.dropped
            self._claimed = False
            return None
        self._claimed = True
        return self._slots[self._head % self.capacity]

    def commit(self) -> None:
        """REAL-TIME. Publish the claimed slot (advance ``HEAD``); no-op without a claim."""
        if self._claimed:
            self._claimed = False
            self._head += 1
            self.counters[HEAD] = self._head

    # ------------------------------------------------------------ consumer

    def pending(self, lag: int = 1) -> int:
        """Records readable now: those below ``HEAD - lag`` not yet released."""
        return max(0, int(self.counters[HEAD]) - lag - self._tail)

    def read(self, lag: int = 1, limit: int | None = None) -> tuple[int, np.ndarray]:
        """``(seq, records)``: a copy of up to ``limit`` readable records, the first one's number.

        Call :meth:`release` with the count once they are processed.
        """
        count = self.pending(lag)
        if limit is not None:
            count = min(count, limit)
        start = self._tail % self.capacity
        stop = start + count
        if stop <= self.capacity:
            block = self.records[start:stop].copy()
        else:
            block = np.concatenate([self.records[start:], self.records[: stop - self.capacity]])
        return self._tail, block

    def release(self, count: int) -> None:
        """Free ``count`` read records for the producer (advance ``TAIL``)."""
        self._tail += count
        self.counters[TAIL] = self._tail

    def close(self, unlink: bool = False) -> None:
        """Drop the views and close the block; the creator passes ``unlink=True``."""
        self._slots = []
        self.counters = self.records = None  # type: ignore[assignment]
        with contextlib.suppress(BufferError):  # a caller still holds a record view
            self.shm.close()
        if unlink:
            self.shm.unlink()
