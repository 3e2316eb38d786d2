"""A run record spilled to disk (``server.engine.record.Spill``): mapped from unlinked files, read as ndarrays."""

from __future__ import annotations

import os

import numpy as np
import pytest

from server.engine.record import RunRecord, Spill, SpillError, _mapping, default_spill_dir, is_spilled, load_run, release_pages
from server.engine.simulation import Simulation
from server.schema import load_preset


def test_large_arrays_are_mapped_from_files_already_unlinked_and_small_ones_stay_in_memory(tmp_path):
    spill = Spill(tmp_path, threshold=4096)
    rec = RunRecord.allocate(1000, 10, 3, noise=True, params={"a": 1}, spill=spill)
    big = {k for k, v in rec.arrays.items() if v.nbytes >= 4096}
    assert big == {"t", "q", "dq", "q_ref", "dq_ref", "u", "q_true", "dq_true"}  # (1000, 3) float64: 24 KB
    assert all(is_spilled(rec.arrays[k]) for k in big)
    assert not any(is_spilled(v) for k, v in rec.arrays.items() if k not in big)  # 10 rows: a few hundred bytes
    assert all(type(v) is np.ndarray and not v.any() for v in rec.arrays.values())  # plain ndarrays of zeros
    assert os.listdir(tmp_path) == []  # nothing left in the folder, even while mapped
    assert not is_spilled(np.zeros(10_000))


def test_spilled_values_round_trip_through_the_npz(tmp_path):
    spill = Spill(tmp_path, threshold=1024)
    rec = RunRecord.allocate(500, 60, 2, noise=False, params={"x": 2}, spill=spill)
    rng = np.random.default_rng(0)
    q = rng.normal(size=(500, 2))
    rec.arrays["q"][:] = q
    rec.arrays["u_c"][:50] = 7.0
    rec.n_samples, rec.n_monitor = 400, 50
    assert np.array_equal(rec.arrays["q"], q)
    run = load_run(rec.save_npz(tmp_path / "out" / "run.npz"))
    assert np.array_equal(run.arrays["q"], q[:400]) and np.all(run.arrays["u_c"] == 7.0)
    assert run.arrays["u_c"].shape == (50, 2) and run.params == {"x": 2}
    assert os.listdir(tmp_path) == ["out"]


def test_grow_monitor_keeps_the_filled_rows_and_spills_the_new_arrays(tmp_path):
    spill = Spill(tmp_path, threshold=1024)
    rec = RunRecord.allocate(100, 100, 2, noise=False, params={}, spill=spill)
    rec.arrays["xi"][:80] = np.arange(160.0).reshape(80, 2)
    rec.arrays["mon_idx"][:80] = np.arange(80)
    rec.n_monitor = 80
    old = rec.arrays["xi"]
    rec.grow_monitor(400)
    assert rec.monitor_capacity == 400 and rec.arrays["xi"] is not old
    assert np.array_equal(rec.arrays["xi"][:80], np.arange(160.0).reshape(80, 2))
    assert np.array_equal(rec.arrays["mon_idx"][:80], np.arange(80))
    assert not rec.arrays["xi"][80:].any()
    assert is_spilled(rec.arrays["xi"]) and is_spilled(rec.arrays["mon_idx"])  # 6.4 KB, 3.2 KB
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("noise", [False, True])
def test_a_spilled_run_records_exactly_what_one_in_memory_does(tmp_path, noise):
    extra = ["simulation.noise.q_std=1e-4", "simulation.noise.dq_std=1e-3"] if noise else []
    p = load_preset("iiwa14_paper", ["simulation.duration=0.2", *extra])
    a = Simulation(p).run().record
    sim = Simulation(p, spill=Spill(tmp_path, threshold=1024))
    assert is_spilled(sim.t) and not sim.t.flags.writeable
    assert is_spilled(sim.q_ref) and is_spilled(sim.dq_ref) and not sim.q_ref.flags.writeable  # moved to disk once
    again = Simulation(p, spill=Spill(tmp_path, threshold=1024))
    assert again.q_ref is sim.q_ref and np.array_equal(sim.q_ref, a.arrays["q_ref"])  # the seats share one copy
    assert not noise or (is_spilled(sim.noise_q) and is_spilled(sim.noise_dq))
    b = sim.run().record
    assert b.spill is not None and is_spilled(b.arrays["q"])
    va, vb = a.view(), b.view()
    assert va.keys() == vb.keys()
    for k in va:
        assert np.array_equal(va[k], vb[k]), k


def test_a_spill_directory_that_cannot_be_written_is_refused_naming_the_flag(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(SpillError, match=r"--spill-dir .*afile/records: cannot write a file there"):
        Spill(afile / "records")
    with pytest.raises(SpillError, match="--spill-dir /dev/shm/petc: /dev/shm is memory, not disk"):
        Spill("/dev/shm/petc")
    made = Spill(tmp_path / "new" / "records")  # made if missing
    assert made.directory.is_dir() and made.free_bytes() > 0


def test_the_default_spill_directory_is_under_the_users_cache(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert default_spill_dir() == tmp_path / "petc" / "records"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert default_spill_dir() == tmp_path / "home" / ".cache" / "petc" / "records"


def _rss_file_mb() -> float:
    """[MB] The process's resident file-backed pages (a spilled array's, once touched)."""
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("RssFile:")) / 2**10


def test_released_pages_leave_the_rss_and_the_values_stay(tmp_path):
    a = Spill(tmp_path).zeros((4096, 2048))  # 64 MB
    a[...] = np.arange(a.shape[1])  # every page touched: resident
    before = _rss_file_mb()
    assert release_pages(a[10:])  # a view finds its mapping
    assert before - _rss_file_mb() > 48  # the whole mapping given back, not just the view's part
    assert a[-1, -1] == a.shape[1] - 1 and np.array_equal(a[7], np.arange(a.shape[1]))  # read back from the file
    assert not release_pages(np.zeros(10))  # in memory: nothing to give back


def test_a_kept_run_of_a_seat_gives_its_pages_back(tmp_path):
    from server.live.runs import trimmed_record

    sim = Simulation(load_preset("iiwa14_paper", ["simulation.duration=5"]), spill=Spill(tmp_path))
    sim.advance(sim.n_samples)
    full = sim.record.view()
    before = _rss_file_mb()
    kept = trimmed_record(sim.record)
    assert before - _rss_file_mb() > 6  # q, dq, u (2.8 MB each: spilled) of its 50,000 samples left the RSS
    for k, v in kept.view().items():
        assert np.array_equal(v, full[k]), k  # and still read the same


def test_pack_puts_every_array_in_one_mapped_file_whatever_its_size(tmp_path):
    spill = Spill(tmp_path)  # the default threshold: each of these alone would stay in memory
    rng = np.random.default_rng(1)
    given = {"q": rng.normal(size=(31, 7)), "event": rng.random(31) > 0.5, "mon_idx": np.arange(5), "none": np.zeros((0, 7))}
    packed = spill.pack(given)
    assert packed.keys() == given.keys()
    for k, v in given.items():
        assert is_spilled(packed[k]) and packed[k].dtype == v.dtype and np.array_equal(packed[k], v), k
    assert len({id(_mapping(packed[k])) for k in ("q", "event", "mon_idx")}) == 1  # one mapping, not one per array
    assert all(packed[k].ctypes.data % 64 == 0 for k in ("q", "event", "mon_idx"))
    assert os.listdir(tmp_path) == []
    assert release_pages(packed["q"]) and np.array_equal(packed["event"], given["event"])  # read back from the file


def test_a_kept_run_of_a_spilled_record_leaves_no_array_in_memory(tmp_path):
    from server.live.runs import trimmed_record

    p = load_preset("iiwa14_paper", ["simulation.duration=0.2"])
    sim = Simulation(p, spill=Spill(tmp_path))  # 0.2 s: no array reaches the 1-MB threshold
    assert is_spilled(sim.q_ref) and sim.q_ref is Simulation(p, spill=Spill(tmp_path)).q_ref  # shared, on disk
    rec = sim.run().record
    assert not is_spilled(rec.arrays["q"])  # the running record: in memory
    kept = trimmed_record(rec)
    assert all(is_spilled(v) for v in kept.arrays.values()), [k for k, v in kept.arrays.items() if not is_spilled(v)]
    assert kept.arrays["q_ref"] is not None and np.shares_memory(kept.arrays["q_ref"], sim.q_ref)  # not copied
    for k, v in rec.view().items():
        assert np.array_equal(kept.arrays[k], v), k
