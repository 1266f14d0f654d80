"""The simulator's per-step trace (t, x, v, u, on_time, source), streamed as the run goes.

Rows go to ``<trace>.part`` in blocks of :data:`BLOCK_ROWS` (float64 ``t, x, v, u, on_time,
source code``),
so memory stays bounded whatever the duration and a run that is stopped (or killed) keeps what
it ran; :meth:`TraceWriter.close` turns the part file into the ``trace.npz`` every tool reads
(arrays ``t``, ``x``, ``v``, ``u``, ``on_time`` and ``source``, the controller applied per step or
``watchdog``), also streaming, and removes it. :func:`finish_trace` does the same for a part file
a killed simulator left behind.
"""

from __future__ import annotations

import contextlib
import json
import os
import zipfile
from array import array
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

#: Rows buffered before they are appended to the part file (32 KiB of data at 5 columns).
BLOCK_ROWS = 1024
COLUMNS = ("t", "x", "v", "u", "on_time")
PART_SUFFIX = ".part"


def part_path(path: Path) -> Path:
    return path.with_name(path.name + PART_SUFFIX)


def names_path(path: Path) -> Path:
    return path.with_name(path.name + PART_SUFFIX + ".json")


class TraceWriter:
    """Appends one row per step; :meth:`close` writes the ``.npz`` (see the module docstring)."""

    def __init__(self, path: str | os.PathLike[str], sources: Sequence[str]) -> None:
        self.path = Path(path)
        self.sources = list(sources)
        self._codes = {name: i for i, name in enumerate(self.sources)}
        self._block = array("d")
        self._fill = 0
        self.rows = 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        names_path(self.path).write_text(json.dumps(self.sources))
        self._file = open(part_path(self.path), "wb")  # noqa: SIM115 - closed in close()

    def append(
        self, t: float, x: float, v: float, u: float, source: str, on_time: bool = True
    ) -> None:
        """One step: time, position, velocity, torque applied, who it came from, and whether
        it was the command answering this step (1.0) or a held / zero one (0.0)."""
        code = self._codes.get(source)
        if code is None:
            code = self._codes[source] = len(self.sources)
            self.sources.append(source)
            names_path(self.path).write_text(json.dumps(self.sources))
        self._block.extend((t, x, v, u, 1.0 if on_time else 0.0, code))
        self._fill += 1
        self.rows += 1
        if self._fill == BLOCK_ROWS:
            self.flush()

    def flush(self) -> None:
        """Append the buffered rows to the part file."""
        if self._fill:
            self._file.write(self._block.tobytes())
            self._file.flush()
            del self._block[:]
            self._fill = 0

    def close(self) -> Path:
        """Write ``trace.npz`` from everything appended and remove the part files."""
        if not self._file.closed:
            self.flush()
            self._file.close()
        return finish_trace(self.path)


def _write_member(
    archive: zipfile.ZipFile, name: str, dtype: np.dtype, count: int, blocks: Iterable[np.ndarray]
) -> None:
    """One ``.npy`` member of ``count`` items written block by block (bounded memory)."""
    with archive.open(f"{name}.npy", "w", force_zip64=True) as member:
        header = {
            "descr": np.lib.format.dtype_to_descr(dtype),
            "fortran_order": False,
            "shape": (count,),
        }
        np.lib.format.write_array_header_2_0(member, header)
        for chunk in blocks:
            member.write(np.ascontiguousarray(chunk, dtype=dtype).tobytes())


def finish_trace(path: str | os.PathLike[str]) -> Path:
    """Turn ``<path>.part`` (and its source names) into ``path`` (``.npz``); returns ``path``."""
    path = Path(path)
    part = part_path(path)
    sources = json.loads(names_path(path).read_text()) if names_path(path).exists() else []
    width = len(COLUMNS) + 1
    size = part.stat().st_size if part.exists() else 0
    rows = size // (8 * width)
    data = (
        np.memmap(part, dtype=np.float64, mode="r", shape=(rows, width))
        if rows
        else np.empty((0, width))
    )
    names = np.array(sources or [""], dtype=str)
    step = 1 << 16
    tmp = path.with_name(path.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as archive:
        for j, column in enumerate(COLUMNS):
            blocks = (data[i : i + step, j] for i in range(0, rows, step))
            _write_member(archive, column, np.dtype(np.float64), rows, blocks)
        codes = (data[i : i + step, -1].astype(np.int64) for i in range(0, rows, step))
        _write_member(archive, "source", names.dtype, rows, (names[c] for c in codes))
    del data
    tmp.replace(path)
    for leftover in (part, names_path(path)):
        with contextlib.suppress(FileNotFoundError):
            leftover.unlink()
    return path
