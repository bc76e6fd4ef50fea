"""Per-step columns whose memory stays flat however long the run: old blocks go to disk.

A run's table is written by step, in step order (a row may come late, but not more than a
block late), and read whole only at the end.  So :class:`SpilledColumns` keeps the last two
blocks of :data:`BLOCK_STEPS` steps in memory and appends older ones to an anonymous
temporary file; :meth:`SpilledColumns.read` brings everything back.  A 24 h run at 100 Hz
keeps ~2 blocks in memory during the run instead of 8.6 million rows.

A row is kept as it was put (its tuple or mapping, appended to a list) and written into
the block arrays a block at a time: a step costs a list append, not an array write per
column.
"""

from __future__ import annotations

import tempfile
from collections.abc import Mapping, Sequence
from typing import IO

import numpy as np

#: Steps per block (82 s at 100 Hz): a run shorter than two blocks never touches the disk.
BLOCK_STEPS = 8192
#: Steps a block holds when it is made (it grows, doubling, to :data:`BLOCK_STEPS`).
FIRST_CAPACITY = 256


class SpilledColumns:
    """Named columns indexed by step, in blocks; blocks older than the last two on disk.

    Parameters
    ----------
    names : tuple of str
        The columns every row has (more, e.g. a law's internals, may appear later).
    dtype : numpy dtype
        The columns' type (NaN fill for floats, 0 for integers).
    block_steps : int
        Steps per block.
    fields : tuple of int, optional
        Where each name's value sits in a row given as a tuple (default: in order, from
        the first), so a record such as a :class:`~bench.session.rows.PlantRow` can be
        put as it is.
    """

    def __init__(
        self,
        names: tuple[str, ...] = (),
        dtype: type = np.float64,
        block_steps: int = BLOCK_STEPS,
        *,
        fields: tuple[int, ...] | None = None,
    ) -> None:
        self.names: list[str] = list(names)
        self._index = {name: i for i, name in enumerate(self.names)}
        self.dtype = np.dtype(dtype)
        self.fill = np.nan if self.dtype.kind == "f" else 0
        self.block_steps = block_steps
        self._blocks: dict[int, np.ndarray] = {}  # block -> (names, steps) array
        self._filled: dict[int, np.ndarray] = {}
        self._file: IO[bytes] | None = None
        self._on_disk: list[tuple[int, int, int]] = []  # (block, offset, names then)
        self._first_in_memory = 0
        self._fields = tuple(fields) if fields is not None else None
        # rows not yet in a block, all of one shape: a tuple's length, or a mapping's names
        self._rows: list[tuple] = []
        self._steps: list[int] = []
        self._shape: int | tuple[str, ...] | None = None

    def _block(self, b: int, need: int) -> np.ndarray:
        """Block ``b``, made or grown to hold its first ``need`` steps (blocks older than
        the last two go to disk).

        A block holds as many steps as it was given so far (at least
        :data:`FIRST_CAPACITY`, doubling, at most :attr:`block_steps`), not a whole block
        from the start: a short run touches the memory it fills, not 8192 steps of every
        column (the page faults of a fresh ``np.full`` of a block, 19 columns × 64 kB,
        cost a 2000-step run 0.5-0.8 µs a step, docs/performance.md).
        """
        block = self._blocks.get(b)
        if block is not None and block.shape[1] >= need:
            return block
        size = min(self.block_steps, max(FIRST_CAPACITY, 1 << (need - 1).bit_length()))
        if block is not None:
            size = max(size, min(self.block_steps, 2 * block.shape[1]))
        grown = np.full((len(self.names), size), self.fill, self.dtype)
        filled = np.zeros(size, dtype=bool)
        if block is not None:
            grown[:, : block.shape[1]] = block
            filled[: block.shape[1]] = self._filled[b]
        self._blocks[b] = grown
        self._filled[b] = filled
        if block is None:
            for old in [x for x in self._blocks if x < b - 1]:
                self._spill(old)
        return grown

    def put(self, k: int, values: Mapping[str, float] | tuple[float, ...]) -> None:
        """Row ``k``: a value per name (a tuple in :attr:`names` order, or a mapping).

        A mapping's values are taken now (a tuple is kept as it is); both are written into
        their block later, a block's worth at a time.
        """
        if isinstance(values, tuple):
            shape: int | tuple[str, ...] = len(values)
        else:
            shape = tuple(values)
            values = tuple(values.values())
        self._take_shape(shape)
        self._rows.append(values)
        self._steps.append(k)
        if len(self._rows) >= self.block_steps:
            self._write_rows()

    def _take_shape(self, shape: int | tuple[str, ...]) -> None:
        """Rows of another shape from here on: the rows held so far go into their block."""
        if shape != self._shape:
            self._write_rows()
            self._shape = shape

    def put_many(
        self, steps: Sequence[int], rows: Sequence[tuple], names: tuple[str, ...] | None = None
    ) -> None:
        """Rows ``steps``, in that order, all of one shape: :meth:`put` of each, in one call.

        ``names`` says what the values of a row are (as a mapping's keys would); without
        it, they are in :attr:`names` order, as a tuple given to :meth:`put`.
        """
        if not rows:
            return
        self._take_shape(names if names is not None else len(rows[0]))
        self._rows.extend(rows)
        self._steps.extend(steps)
        if len(self._rows) >= self.block_steps:
            self._write_rows()

    def put_columns(
        self, steps: np.ndarray, table: np.ndarray, names: tuple[str, ...] | None = None
    ) -> None:
        """Rows ``steps`` given by column: ``table[j]`` is the j-th name's values at
        ``steps`` (``names``, or :attr:`names` in order), as :meth:`put_many` of its rows
        would put them, without making the rows (the rows put before go in first)."""
        if not len(steps):
            return
        self._write_rows()
        if names is None:
            columns = list(range(table.shape[0]))
        else:
            columns = [self._index[n] if n in self._index else self._add(n) for n in names]
        ks = np.asarray(steps, dtype=np.int64)
        table = np.asarray(table, self.dtype)
        if len(ks) > 1 and not bool(np.all(ks[1:] > ks[:-1])):  # repeats: the later wins
            for j in range(len(ks)):
                self._write(ks[j : j + 1], columns, table[:, j : j + 1])
        else:
            self._write(ks, columns, table)

    def _write_rows(self) -> None:
        """The rows put since the last call, into their blocks, in the order put."""
        rows, steps, shape = self._rows, self._steps, self._shape
        if not rows:
            return
        self._rows, self._steps = [], []
        if isinstance(shape, tuple):  # a mapping's names: its values in that order
            columns = [self._index[n] if n in self._index else self._add(n) for n in shape]
            picks: Sequence[int] = range(len(shape))
        else:
            picks = self._fields if self._fields is not None else range(shape)
            columns = list(range(len(picks)))
        ks = np.array(steps, dtype=np.int64)
        by_field = list(zip(*rows, strict=True))
        table = np.array([by_field[p] for p in picks], self.dtype).reshape(len(picks), len(rows))
        if len(set(steps)) < len(steps):  # a step put twice: row by row, the later wins
            for j in range(len(rows)):
                self._write(ks[j : j + 1], columns, table[:, j : j + 1])
        else:
            self._write(ks, columns, table)

    def _write(self, ks: np.ndarray, columns: list[int], table: np.ndarray) -> None:
        blocks, index = np.divmod(ks, self.block_steps)
        first = int(blocks.min())
        for b in [first] if first == blocks.max() else sorted(set(blocks.tolist())):
            if b < self._first_in_memory:
                continue  # already on disk: a row this late is dropped (see the docstring)
            here = blocks == b
            i = index[here]
            block = self._block(b, int(i.max()) + 1)
            values = table if len(i) == len(ks) else table[:, here]
            lo = int(i[0])
            if len(i) > 1 and bool(np.all(np.diff(i) == 1)):  # consecutive steps: a slice
                block[columns, lo : lo + len(i)] = values
                self._filled[b][lo : lo + len(i)] = True
            else:
                block[np.ix_(columns, i)] = values
                self._filled[b][i] = True

    def _add(self, name: str) -> int:
        self._index[name] = len(self.names)
        self.names.append(name)
        for b, block in self._blocks.items():
            extra = np.full((1, block.shape[1]), self.fill, self.dtype)
            self._blocks[b] = np.vstack([block, extra])
        return self._index[name]

    def _spill(self, b: int) -> None:
        if self._file is None:
            # lives as long as the table (closed by close(), or removed with the process)
            self._file = tempfile.TemporaryFile(prefix="drillbench-table-")  # noqa: SIM115
        block, filled = self._blocks.pop(b), self._filled.pop(b)
        if block.shape[1] < self.block_steps:  # a block not grown to its size: on disk it is
            whole = np.full((block.shape[0], self.block_steps), self.fill, self.dtype)
            whole[:, : block.shape[1]] = block
            block, filled = (
                whole,
                np.concatenate([filled, np.zeros(self.block_steps - len(filled), dtype=bool)]),
            )
        offset = self._file.seek(0, 2)
        self._file.write(filled.tobytes())
        self._file.write(np.ascontiguousarray(block).tobytes())
        self._on_disk.append((b, offset, block.shape[0]))
        self._first_in_memory = max(self._first_in_memory, b + 1)

    def read(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Every step filled so far (ascending) and each column at those steps."""
        self._write_rows()
        n, names = self.block_steps, len(self.names)
        parts: list[tuple[int, np.ndarray, np.ndarray]] = []
        for b, offset, rows in self._on_disk:
            assert self._file is not None
            self._file.seek(offset)
            filled = np.frombuffer(self._file.read(n), dtype=bool)
            data = np.frombuffer(self._file.read(rows * n * self.dtype.itemsize), self.dtype)
            parts.append((b, filled, data.reshape(rows, n)))
        parts += [(b, self._filled[b], self._blocks[b]) for b in sorted(self._blocks)]
        steps, columns = [], []
        for b, filled, data in parts:
            idx = np.flatnonzero(filled)
            steps.append(idx + b * n)
            block = np.full((names, len(idx)), self.fill, self.dtype)
            block[: data.shape[0]] = data[:, idx]
            columns.append(block)
        if not steps:
            return np.zeros(0, dtype=np.int64), {m: np.zeros(0, self.dtype) for m in self.names}
        table = np.concatenate(columns, axis=1)
        return np.concatenate(steps), {m: table[j].copy() for j, m in enumerate(self.names)}

    def close(self) -> None:
        """Drop the file (the columns are gone)."""
        if self._file is not None:
            self._file.close()
            self._file = None
