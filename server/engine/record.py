"""The run record: the arrays of one run, saved as ``.npz`` for offline analysis.

Names and shapes (outside tools read them; keep them exactly):

- ``t`` (N,): [s] base sample times k dt.
- ``q``, ``dq``, ``q_ref``, ``dq_ref``, ``u`` (N, n): the state sampled at t
  (what the law saw: with measurement noise on, the noisy values), the
  reference, and the command applied on [t, t + dt). ``u`` is the
  controller's command, without the FR3's own gravity torque.
- ``q_true``, ``dq_true`` (N, n): the plant's state; only with noise on.
- ``mon_idx`` (M,) int: indices into ``t`` of the monitoring instants.
- ``u_c`` (M, n): the law's output there; ``chi`` (M, 2n): the chi used
  there; ``event`` (M,) bool; ``xi``, ``psi_lo``, ``psi_hi`` (M, n).
- ``params``: the fully resolved preset as JSON text (a 0-d string array),
  the parameters at the start of the run.
- ``param_changes``: JSON text (a 0-d string array) of a list of
  ``{"mon_index": j, "params": {...the full resolved preset...}}``, each in
  force from monitoring instant j (row j of the ``mon_*`` arrays) on; ``[]``
  for a run that was never retuned.

A record's arrays are allocated in memory, or (a classroom seat, ``petc serve
--classroom``) spilled to disk by a :class:`Spill`: an array over its
threshold is a shared mapping of a file that is unlinked as soon as it is
mapped, so readers see a plain ndarray, the kernel writes its pages back and
drops them under memory pressure (file-backed, not anonymous memory), and
nothing is left on disk once the array is gone, even after a crash.
"""

from __future__ import annotations

import errno
import io
import json
import math
import mmap
import os
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "RunRecord",
    "LoadedRun",
    "Spill",
    "SpillError",
    "default_spill_dir",
    "is_spilled",
    "release_pages",
    "load_npz",
    "load_run",
    "json_safe",
    "monitor_rows",
    "record_nbytes",
]

SAMPLE_ARRAYS = ("t", "q", "dq", "q_ref", "dq_ref", "u")
NOISE_ARRAYS = ("q_true", "dq_true")
MONITOR_ARRAYS = ("mon_idx", "u_c", "chi", "event", "xi", "psi_lo", "psi_hi")


_ROW_BYTES_PER_JOINT = 8 * (1 + 2 + 3)  # u_c, chi (2n), xi, psi_lo, psi_hi: float64


def monitor_rows(n_samples: int, steps_per_monitor: int) -> int:
    """Monitoring rows a run of ``n_samples`` samples fills at most with one instant every ``steps_per_monitor``."""
    return -(-int(n_samples) // max(1, int(steps_per_monitor))) + 1


def record_nbytes(n_samples: int, n: int, steps_per_monitor: int, *, noise: bool) -> int:
    """[bytes] The arrays of a record allocated by :meth:`RunRecord.allocate` for a run (``t``, ``q_ref`` and
    ``dq_ref`` counted too, though a run may share them), as :meth:`RunRecord.nbytes` reads them."""
    per_sample = 8 + 8 * n * (len(SAMPLE_ARRAYS) - 1 + (len(NOISE_ARRAYS) if noise else 0))
    per_row = 8 + 1 + _ROW_BYTES_PER_JOINT * n  # mon_idx, event, the rest
    return int(n_samples) * per_sample + monitor_rows(n_samples, steps_per_monitor) * per_row


SPILL_THRESHOLD = 1 << 20
"""[bytes] Arrays at least this large are spilled (:class:`Spill`); the smaller stay in memory."""
_PACK_ALIGN = 64
"""[bytes] Where each array of :meth:`Spill.pack` starts (a cache line)."""


class SpillError(ValueError):
    """A spill directory that cannot be used (the message names ``--spill-dir`` and why)."""


def default_spill_dir() -> Path:
    """``$XDG_CACHE_HOME/petc/records``, or ``~/.cache/petc/records`` (never ``/dev/shm``: that is memory)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "petc" / "records"


@dataclass(frozen=True)
class Spill:
    """Where a run's large arrays go instead of memory: files of ``directory``, mapped, then unlinked.

    Args:
        directory: A writable folder on a disk (made if missing).
        threshold: [bytes] Arrays smaller than this stay in memory.

    Raises:
        SpillError: ``directory`` is in ``/dev/shm`` (memory, not disk) or cannot be written (naming ``--spill-dir``).
    """

    directory: Path
    threshold: int = SPILL_THRESHOLD

    def __post_init__(self) -> None:
        d = Path(self.directory).expanduser().absolute()
        object.__setattr__(self, "directory", d)
        if d == Path("/dev/shm") or Path("/dev/shm") in d.parents:
            raise SpillError(f"--spill-dir {d}: /dev/shm is memory, not disk; give a folder on a disk")
        try:
            d.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryFile(dir=d):
                pass
        except OSError as e:
            raise SpillError(f"--spill-dir {d}: cannot write a file there ({e.strerror or e}); give a writable folder") from e

    def free_bytes(self) -> int:
        """[bytes] Free space on the directory's disk (``shutil.disk_usage``)."""
        import shutil

        return int(shutil.disk_usage(self.directory).free)

    def zeros(self, shape: int | tuple[int, ...], dtype: Any = float) -> np.ndarray:
        """``np.zeros(shape, dtype)``, mapped from an unlinked file of :attr:`directory` if it is at least
        :attr:`threshold` bytes; the blocks are reserved at once, so a full disk is an ``OSError`` here, not a
        crash when a page is written."""
        shape = (shape,) if isinstance(shape, int) else tuple(shape)
        dtype = np.dtype(dtype)
        nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        if nbytes < max(1, self.threshold):
            return np.zeros(shape, dtype=dtype)
        return np.frombuffer(self._map(nbytes), dtype=dtype).reshape(shape)

    def pack(self, arrays: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Copies of ``arrays`` side by side in one mapped file, whatever their sizes.

        For what is kept on disk as a whole (a finished run, a shared
        reference): one mapping for all its arrays, none left in memory for
        being under :attr:`threshold`. A 12-s run at 1 kHz has no array over
        1 MB, so without this 20 kept runs of each of 30 seats stayed in the
        process's anonymous memory.
        """
        offsets: dict[str, int] = {}
        end = 0
        for k, a in arrays.items():
            offsets[k] = end = -(-end // _PACK_ALIGN) * _PACK_ALIGN
            end += int(a.nbytes)
        buf = self._map(max(end, 1))
        out: dict[str, np.ndarray] = {}
        for k, a in arrays.items():
            a = np.asarray(a)
            v = np.frombuffer(buf, dtype=a.dtype, count=a.size, offset=offsets[k]).reshape(a.shape)
            v[...] = a
            out[k] = v
        return out

    def _map(self, nbytes: int) -> mmap.mmap:
        """A shared writable mapping of ``nbytes`` of a new, already unlinked file of :attr:`directory`."""
        fd, name = tempfile.mkstemp(prefix="run-", suffix=".bin", dir=self.directory)
        try:
            os.unlink(name)  # gone from the folder now; the blocks live until the mapping is
            try:
                os.posix_fallocate(fd, 0, nbytes)
            except OSError as e:
                if e.errno not in (errno.EOPNOTSUPP, errno.EINVAL):
                    raise OSError(e.errno, f"no room for a {nbytes / 2**20:.0f} MB record array in {self.directory}") from e
                os.ftruncate(fd, nbytes)  # a file system without fallocate: sparse
            return mmap.mmap(fd, nbytes, flags=mmap.MAP_SHARED, prot=mmap.PROT_READ | mmap.PROT_WRITE)
        finally:
            os.close(fd)

    def copy(self, a: np.ndarray) -> np.ndarray:
        """A copy of ``a`` allocated as :meth:`zeros` allocates."""
        out = self.zeros(a.shape, a.dtype)
        out[...] = a
        return out


def _mapping(a: np.ndarray) -> mmap.mmap | np.memmap | None:
    """The file mapping ``a`` is (a view of), or None for an array in memory."""
    base: Any = a
    while base is not None:
        if isinstance(base, (mmap.mmap, np.memmap)):
            return base
        base = getattr(base, "base", None) if isinstance(base, np.ndarray) else getattr(base, "obj", None)
    return None


def is_spilled(a: np.ndarray) -> bool:
    """Whether ``a`` is (a view of) an array :meth:`Spill.zeros` mapped from a file."""
    return _mapping(a) is not None


def release_pages(a: np.ndarray) -> bool:
    """Give back the process's resident pages of a spilled array; returns False for one in memory.

    ``madvise(MADV_DONTNEED)`` on the shared file mapping: the data stays in
    the file (and in the page cache, which the kernel writes back and drops
    when it needs the memory), a later read faults it in again, and the
    process's RSS no longer counts it. For a finished run kept for the run
    list: written no more, read seldom (a pin, an export).
    """
    mm = _mapping(a)
    if mm is None or not hasattr(mmap, "MADV_DONTNEED"):
        return False
    if isinstance(mm, np.memmap):
        mm = mm._mmap  # numpy's memmap keeps its mmap there
        if mm is None:
            return False
    mm.madvise(mmap.MADV_DONTNEED)
    return True


def _zeros(spill: Spill | None, shape: int | tuple[int, ...], dtype: Any = float) -> np.ndarray:
    return np.zeros(shape, dtype=dtype) if spill is None else spill.zeros(shape, dtype)


@dataclass
class RunRecord:
    """Preallocated arrays of one run, filled by the loop in place.

    Attributes:
        arrays: Name -> array, as listed in the module docstring.
        params: The fully resolved preset (JSON-serialisable dict) at the start.
        param_changes: ``{"mon_index": j, "params": resolved preset}`` per
            retune, in force from monitoring row j on (appended by the loop).
        n_samples: Samples filled so far (the loop's progress).
        n_monitor: Monitoring instants filled so far.
        spill: Where its large arrays were allocated (None: in memory); :meth:`grow_monitor` allocates there too.
    """

    arrays: dict[str, np.ndarray]
    params: dict[str, Any]
    n_samples: int = 0
    n_monitor: int = 0
    param_changes: list[dict[str, Any]] = field(default_factory=list)
    spill: Spill | None = field(default=None, repr=False)

    @classmethod
    def allocate(
        cls,
        n_samples: int,
        n_monitor: int,
        n: int,
        *,
        noise: bool,
        params: dict[str, Any],
        given: dict[str, np.ndarray] | None = None,
        spill: Spill | None = None,
    ) -> RunRecord:
        """Arrays for ``n_samples`` base samples and ``n_monitor`` monitoring instants of an n-joint arm.

        ``given``: arrays held as they are, not allocated (a run's ``t``, ``q_ref`` and ``dq_ref``,
        read-only and shared by the runs of one reference: a classroom's seats hold one copy).
        ``spill``: allocate the large arrays on disk (:class:`Spill`); None: in memory.
        """
        given = given or {}
        a: dict[str, np.ndarray] = {}
        for k in SAMPLE_ARRAYS + (NOISE_ARRAYS if noise else ()):
            if k in given:
                a[k] = given[k]
            else:
                a[k] = _zeros(spill, n_samples) if k == "t" else _zeros(spill, (n_samples, n))
        a["mon_idx"] = _zeros(spill, n_monitor, np.int64)
        a["u_c"] = _zeros(spill, (n_monitor, n))
        a["chi"] = _zeros(spill, (n_monitor, 2 * n))
        a["event"] = _zeros(spill, n_monitor, np.bool_)
        for k in ("xi", "psi_lo", "psi_hi"):
            a[k] = _zeros(spill, (n_monitor, n))
        return cls(arrays=a, params=params, spill=spill)

    @property
    def monitor_capacity(self) -> int:
        """Monitoring rows allocated."""
        return int(self.arrays["mon_idx"].shape[0])

    def grow_monitor(self, rows: int) -> None:
        """Hold at least ``rows`` monitoring rows (the filled ones copied; a retune to a shorter h needs more).

        The arrays are replaced, not resized: a reader's earlier views stay valid.
        """
        if rows <= self.monitor_capacity:
            return
        for k in MONITOR_ARRAYS:
            old = self.arrays[k]
            new = _zeros(self.spill, (rows,) + old.shape[1:], old.dtype)
            new[: self.n_monitor] = old[: self.n_monitor]
            self.arrays[k] = new

    def nbytes(self) -> int:
        """[bytes] The arrays allocated (shared ones included)."""
        return sum(int(v.nbytes) for v in self.arrays.values())

    def parameter_sets(self) -> tuple[np.ndarray, list[dict[str, Any]]]:
        """(first monitoring row of each parameter set, its resolved preset): the start, then each retune."""
        starts = np.array([0] + [int(c["mon_index"]) for c in self.param_changes], dtype=np.int64)
        return starts, [self.params] + [c["params"] for c in self.param_changes]

    def set_index(self, mon_rows: np.ndarray) -> np.ndarray:
        """Index into :meth:`parameter_sets` of the set in force at each monitoring row."""
        starts, _ = self.parameter_sets()
        return np.searchsorted(starts, np.asarray(mon_rows), side="right") - 1

    def in_force(self, mon_rows: np.ndarray, *path: str) -> np.ndarray:
        """The value at ``path`` (e.g. ``"trigger", "alpha"``) in force at each monitoring row.

        Per-joint values give shape (len(mon_rows), n).
        """
        starts, sets = self.parameter_sets()  # once: the loop may append a retune meanwhile
        values = []
        for p in sets:
            for key in path:
                p = p[key]
            values.append(p)
        index = np.searchsorted(starts, np.asarray(mon_rows), side="right") - 1
        return np.asarray(values, dtype=float)[index]

    def view(self) -> dict[str, np.ndarray]:
        """The filled part of every array (no copy)."""
        out = {}
        for k, v in self.arrays.items():
            out[k] = v[: self.n_monitor] if k in MONITOR_ARRAYS else v[: self.n_samples]
        return out

    def save_npz(self, path: str | Path) -> Path:
        """Write the filled part and ``params`` (JSON, 0-d string array) to ``path``."""
        path = Path(path)
        if path.parent and not path.parent.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "wb") as f:
            self.write_npz(f)
        return path

    def write_npz(self, file: Any) -> None:
        """Write the record as ``.npz`` to an open binary file (see :meth:`save_npz`)."""
        np.savez_compressed(
            file,
            params=np.array(json.dumps(self.params)),
            param_changes=np.array(json.dumps(self.param_changes)),
            **self.view(),
        )

    def npz_bytes(self) -> bytes:
        """The ``.npz`` file as bytes (what ``GET /api/run.npz`` sends)."""
        buf = io.BytesIO()
        self.write_npz(buf)
        return buf.getvalue()


def json_safe(x: Any) -> Any:
    """A JSON-safe copy of metrics or parameters: NaN and inf become null, numpy values plain ones."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, np.generic):
        return json_safe(x.item())
    if isinstance(x, np.ndarray):
        return json_safe(x.tolist())
    return x


@dataclass
class LoadedRun:
    """A record read back from ``.npz``: arrays, start parameters, retunes."""

    arrays: dict[str, np.ndarray]
    params: dict[str, Any]
    param_changes: list[dict[str, Any]]


_JSON_ENTRIES = ("params", "param_changes")


def load_run(file: str | Path | Any) -> LoadedRun:
    """Read a record written by :meth:`RunRecord.save_npz` (a path or a binary file object)."""
    with np.load(file, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k not in _JSON_ENTRIES}
        params = json.loads(str(z["params"]))
        changes = json.loads(str(z["param_changes"])) if "param_changes" in z.files else []
    return LoadedRun(arrays=arrays, params=params, param_changes=changes)


def load_npz(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read a record written by :meth:`RunRecord.save_npz`: (arrays, params); see :func:`load_run`."""
    run = load_run(path)
    return run.arrays, run.params
