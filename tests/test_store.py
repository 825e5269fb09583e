"""The HDF5 study file (schema 2): layout per store level, exact round trips, shared
arrays, resume and refusal, run history, one writer per file, crash recovery."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from fptmpc.analysis.reader import open_study
from fptmpc.engine.closed_loop import run_scenario
from fptmpc.engine.config import config_to_flat
from fptmpc.engine.result import METRIC_NAMES, result_shapes
from fptmpc.store.format import (
    ARRAY_META,
    INTEGER_ARRAYS,
    OPTIONAL_ARRAYS,
    SCHEMA,
    SCHEMA_VERSION,
    cf_units,
    from_stored,
    reduce_array,
    reduce_block,
    reduce_result,
    row_variables,
)
from fptmpc.store.health import StoreError, clear_open_flags, lock_path
from fptmpc.store.health import lookup3 as _lookup3
from fptmpc.store.inputs import study_fingerprint
from fptmpc.store.read import check_study, open_reader, read_status, text
from fptmpc.store.writer import StudyStore, estimate_scenario_bytes
from fptmpc.studies.spec import parse_study

TEXT = """
[study]
name = "st"
[base]
T = 0.3
[grid]
N = [6, 8]
"controller.A" = [-3.0, -0.3]
[zip]
bound_x = [100.0, 0.001]
"""


@pytest.fixture(scope="module")
def study():
    s = parse_study(TEXT, source="st.toml")
    return s, s.expand()


@pytest.fixture(scope="module")
def results(study):
    return {s.index: run_scenario(s.config) for s in study[1]}


def opts(st, level, **kw):
    return dataclasses.replace(st.store, level=level, **kw)


@pytest.mark.slow
def test_created_file_follows_the_schema(tmp_path, study):
    st, sc = study
    path = tmp_path / "st.h5"
    with StudyStore.open(path, st, sc, options=opts(st, "full")) as store:
        assert store.created and store.pending() == list(range(len(sc)))
        assert lock_path(path).exists()
    assert not lock_path(path).exists()  # removed at the end of the run
    with h5py.File(path, "r") as f:  # closed cleanly: any reader opens it
        a = f.attrs
        assert a["schema"] == SCHEMA and a["schema_version"] == SCHEMA_VERSION == 3
        assert a["Conventions"] == "CF-1.8" and a["store_level"] == "full"
        assert a["study_name"] == "st" and a["study_text"] == TEXT
        assert a["study_fingerprint"] == study_fingerprint(sc)
        assert json.loads(a["axes"]) == ["N", "controller.A", "bound_x"]
        assert json.loads(a["store_options"]) == {"level": "full", "trajectory_step": None,
                                                  "float32": False}
        for k in ("fptmpc_version", "python_version", "numpy_version", "scipy_version",
                  "numba_version", "h5py_version", "hdf5_version", "dask_version",
                  "distributed_version", "host"):
            assert isinstance(a[k], str) and a[k], k
        assert a["cpu_count"] == os.cpu_count() and a["git_dirty"] in (-1, 0, 1)
        assert a["created"].endswith("+00:00")
        t = f["scenarios"]
        S = len(sc)
        assert list(text(t["scenario"])) == [s.name for s in sc]  # the coordinate
        assert t["scenario"].is_scale and t["status"].dims[0][0] == t["scenario"]
        assert list(text(t["id"])) == [s.id for s in sc]
        assert list(text(t["name"])) == [s.name for s in sc]
        assert set(text(t["status"])) == {"pending"}
        assert json.loads(text(t["config_json"], 3)) == config_to_flat(sc[3].config)
        for p in config_to_flat(sc[0].config):
            ds = t[f"params/{p}"]
            assert ds.shape == (S,) and "long_name" in ds.attrs
            assert ("units" in ds.attrs) == (h5py.check_string_dtype(ds.dtype) is None)
        assert t["params/exact.params.k"].attrs["units"] == "N/m"
        assert t["params/T"].attrs["units"] == "s" and t["params/N"].attrs["units"] == "1"
        np.testing.assert_array_equal(t["params/N"][:], [s.config.N for s in sc])
        assert list(text(t["params/solver.method"])) == ["fpt"] * S
        assert text(t["params/nominal.values"], 0) == "[]"
        for m in METRIC_NAMES:
            assert np.isnan(t[f"metrics/{m}"][:]).all()
            assert t[f"metrics/{m}"].attrs["units"] and t[f"metrics/{m}"].attrs["long_name"]
        # two array groups (N = 6, 8); each row knows where its arrays live
        assert sorted(f["arrays"]) == ["g0", "g1"]
        for s in sc:
            g, r = int(t["group"][s.index]), int(t["row"][s.index])
            grp = f[f"arrays/g{g}"]
            assert grp["scenario_index"][r] == s.index
            assert text(grp["scenario"], r) == s.name
            shapes = result_shapes(s.config)
            np.testing.assert_array_equal(grp["time"][:],
                                          np.arange(shapes["t"][0]) * s.config.dt)
            np.testing.assert_array_equal(  # as the engine computes it: steps x dt
                grp["t_horizon"][:], np.arange(shapes["t_horizon"][0]) * 50 * s.config.dt)
            assert grp["x_nominal"].shape == shapes["x_nominal"]  # once per group
            for name, shape in shapes.items():
                if name in ("t", "t_horizon", "x_nominal"):
                    continue
                if name in OPTIONAL_ARRAYS:  # no solver.certificate: NaN, left out
                    assert name not in grp
                    continue
                ds = grp[name]
                want = INTEGER_ARRAYS[name][0] if name in INTEGER_ARRAYS else np.float64
                assert ds.shape[1:] == shape and ds.dtype == want
                assert ds.attrs["units"] == cf_units(ARRAY_META[name][0])
                assert [ds.dims[d].label for d in range(ds.ndim)] == [
                    "scenario", *ARRAY_META[name][2]]
                assert ds.compression in (None, "gzip")
                assert np.isnan(from_stored(name, ds[r])).all()  # NaN until written
        assert f["arrays/g0/x_realized"].chunks == (4, 301)  # small rows share a chunk
        assert text(f["runs/mode"]).tolist() == ["fresh"]
        assert text(f["runs/outcome"], 0) == "finished"


@pytest.mark.parametrize("level", ["full", "summary"])
def test_rows_round_trip_exactly_and_status_is_written(tmp_path, study, results, level):
    st, sc = study
    path = tmp_path / "st.h5"
    with StudyStore.open(path, st, sc, options=opts(st, level)) as store:
        store.write([(i, results[i], 0.01 * i) for i in (0, 1, 5)])
        assert store.pending() == [2, 3, 4, 6, 7]
    with open_reader(path) as f:
        t = f["scenarios"]
        for i in (0, 1, 5):
            g, r = int(t["group"][i]), int(t["row"][i])
            grp = f[f"arrays/g{g}"]
            res = results[i]
            k = int(grp.attrs["k"])
            assert k == (1 if level == "full" else 50)
            for spec in row_variables(level):
                want = reduce_array(spec, res.arrays[spec.source], k)
                if spec.name in OPTIONAL_ARRAYS:  # no solver.certificate: left out
                    assert spec.name not in grp and np.isnan(want).all()
                    continue
                assert grp[spec.name].dtype == spec.dtype  # integer codes as integers
                np.testing.assert_array_equal(from_stored(spec.name, grp[spec.name][r]), want)
            np.testing.assert_array_equal(grp["time"][:], res.arrays["t"][::k])
            np.testing.assert_array_equal(grp["x_nominal"][:], res.arrays["x_nominal"][::k])
            np.testing.assert_array_equal(grp["t_horizon"][:], res.arrays["t_horizon"])
            assert text(t["status"], i) == res.status
            assert text(t["reason"], i) == res.reason
            assert t["diverged_step"][i] == res.diverged_step
            assert t["wall_time_s"][i] == pytest.approx(0.01 * i)
            for m in METRIC_NAMES:
                np.testing.assert_array_equal(t[f"metrics/{m}"][i], res.metrics[m])
        # the zipped bound_x = 0.001 rows diverge, the others are ok
        assert [text(t["status"], i) for i in (0, 1, 5)] == ["ok", "diverged", "diverged"]
        assert "bound_x" in text(t["reason"], 1)
        assert np.isnan(f[f"arrays/g{int(t['group'][2])}/x_realized"][int(t["row"][2])]).all()
    s = read_status(path)
    assert s.to_json() == {"total": 8, "ok": 1, "diverged": 2, "failed": 0, "pending": 5}
    assert [p[0] for p in s.problems] == [sc[1].name, sc[5].name] and s.level == level


@pytest.mark.parametrize("level, kw", [("summary", {}), ("summary", {"float32": True}),
                                       ("metrics", {})])
@pytest.mark.slow
def test_results_reduced_on_the_worker_give_the_same_file(tmp_path, study, results, level, kw):
    """run_batch reduces results to the stored form before they cross the network
    (reduce_result); the file equals one written from the full results."""
    st, sc = study
    o = opts(st, level, **kw)
    files = {}
    for how in ("full", "reduced"):
        path = tmp_path / f"{how}.h5"
        rows = [(i, results[i] if how == "full" else reduce_result(results[i], sc[i].config, o),
                 0.1) for i in range(len(sc))]
        if how == "reduced" and level != "metrics":
            assert rows[0][1].stored_as == (level, 50)
            assert rows[0][1].arrays["x_realized"].shape == (7,)
        with StudyStore.open(path, st, sc, options=o) as store:
            store.write(rows)
        files[how] = path
    with open_reader(files["full"]) as a, open_reader(files["reduced"]) as b:
        names = []
        a.visititems(lambda n, obj: names.append(n) if isinstance(obj, h5py.Dataset) and
                     not n.startswith("runs") else None)
        assert names and set(names) == {n for n in names if n in b}
        for n in names:
            np.testing.assert_array_equal(a[n][()], b[n][()], err_msg=n)
    # reduced for another level than the file's: recorded as failed, with the reason
    other = reduce_result(results[0], sc[0].config, opts(st, "summary", trajectory_step=0.01))
    path = tmp_path / "other.h5"
    with StudyStore.open(path, st, sc, options=opts(st, "summary")) as store:
        store.write([(0, other, 0.1)])
    assert read_status(path).problems[0][1:] == (
        "failed", "result arrays do not match result_shapes: reduced for the store level "
        "'summary' (step 10), the file keeps 'summary' (step 50)")


def test_summary_reductions_are_the_documented_ones(study, results):
    st, sc = study
    res = results[0]
    specs = {s.name: s for s in row_variables("summary")}
    g = res.arrays["grad_norm"]
    final = reduce_array(specs["final_grad_norm"], g, 1)
    expect = [row[np.isfinite(row)][-1] for row in g]
    np.testing.assert_array_equal(final, expect)
    ev = res.arrays["jtj_eigenvalues"]
    np.testing.assert_array_equal(reduce_array(specs["jtj_eigenvalue_min"], ev, 1),
                                  ev.min(axis=1))
    np.testing.assert_array_equal(reduce_array(specs["jtj_eigenvalue_max"], ev, 1),
                                  ev.max(axis=1))
    assert reduce_array(specs["x_realized"], res.arrays["x_realized"], 50).shape == (7,)
    assert "grad_norm" not in specs and "x_plan" not in specs
    for spec in specs.values():  # the writer's block form equals the row form
        rows = [results[i].arrays[spec.source] for i in (0, 1, 2)]
        block = reduce_block(spec, np.stack(rows), 50)
        for j, row in enumerate(rows):
            np.testing.assert_array_equal(from_stored(spec.name, block[j]),
                                          reduce_array(spec, row, 50))


@pytest.mark.slow
def test_metrics_level_and_float32(tmp_path, study, results):
    st, sc = study
    path = tmp_path / "m.h5"
    with StudyStore.open(path, st, sc, options=opts(st, "metrics")) as store:
        store.write([(i, results[i], 0.1) for i in range(len(sc))])
    with open_reader(path) as f:
        assert "arrays" not in f and f.attrs["store_level"] == "metrics"
        assert (f["scenarios/group"][:] == -1).all()
        np.testing.assert_array_equal(f["scenarios/metrics/rms_force"][:],
                                      [results[i].metrics["rms_force"] for i in range(8)])
    path32 = tmp_path / "f32.h5"
    with StudyStore.open(path32, st, sc, options=opts(st, "full", float32=True)) as store:
        store.write([(0, results[0], 0.1)])
    with open_reader(path32) as f:
        x = f["arrays/g0/x_realized"]
        assert x.dtype == np.float32 and f["arrays/g0/grad_norm"].dtype == np.float64
        np.testing.assert_array_equal(x[0], results[0].arrays["x_realized"].astype(np.float32))


def test_nominal_stored_per_row_when_it_varies_and_checked_when_shared(tmp_path):
    text = ('[study]\nname = "nom"\n[base]\nT = 0.2\n[grid]\n'
            '"nominal.amplitude" = [0.4, 0.2]\n')
    st = parse_study(text, source="nom.toml")
    sc = st.expand()
    res = [run_scenario(s.config) for s in sc]
    path = tmp_path / "nom.h5"
    with StudyStore.open(path, st, sc, options=opts(st, "full")) as store:
        store.write([(s.index, r, 0.1) for s, r in zip(sc, res, strict=True)])
    with open_reader(path) as f:
        xn = f["arrays/g0/x_nominal"]
        assert xn.shape == (2, 201) and xn.dims[0].label == "scenario"
        np.testing.assert_array_equal(xn[1], res[1].arrays["x_nominal"])
    # a shared x_nominal that a later row contradicts: that row is failed, with reason
    st1 = parse_study('[study]\nname = "one"\nrepeats = 2\n[base]\nT = 0.2\n', "one.toml")
    sc1 = st1.expand()
    good = run_scenario(sc1[0].config)
    bad = dataclasses.replace(good, arrays={**good.arrays,
                                            "x_nominal": good.arrays["x_nominal"] + 1.0})
    path1 = tmp_path / "one.h5"
    with StudyStore.open(path1, st1, sc1, options=opts(st1, "full")) as store:
        assert store.write([(0, good, 0.1), (1, bad, 0.1)]) == [(1, "ok")]  # as refused
    s = read_status(path1)
    assert s.counts["ok"] == 1 and s.counts["failed"] == 1
    assert "x_nominal differs" in s.problems[0][2]


_SHIFT = {"n": 0}


def _nominal_shifted_per_call(cfg):
    """A run_fn whose every result carries another nominal (the 2nd contradicts the 1st)."""
    res = run_scenario(cfg)
    _SHIFT["n"] += 1
    return dataclasses.replace(res, arrays={**res.arrays,
                                            "x_nominal": res.arrays["x_nominal"] + _SHIFT["n"]})


@pytest.mark.slow
def test_shared_values_are_rewritten_until_a_row_of_the_group_is_finished(tmp_path):
    """A run that died of ENOSPC before its first finished row can leave the group's
    shared datasets reading back as zeros: the resumed run must not fail every row
    against them, but write them again from its first result."""
    st = parse_study('[study]\nname = "sh"\nrepeats = 3\n[base]\nT = 0.2\n', "sh.toml")
    sc = st.expand()
    good = run_scenario(sc[0].config)
    path = tmp_path / "sh.h5"
    StudyStore.open(path, st, sc, options=opts(st, "full")).close()
    with h5py.File(path, "r+") as f:  # what the disk kept of a write that never finished
        for name in ("x_nominal", "time", "t_horizon"):
            f[f"arrays/g0/{name}"][...] = 0.0
    with StudyStore.open(path, st, sc, options=opts(st, "full")) as store:
        assert store.write([(0, good, 0.1), (1, good, 0.1)]) == []
    with open_reader(path) as f:
        assert text(f["scenarios/status"], slice(0, 2)).tolist() == ["ok", "ok"]
        np.testing.assert_array_equal(f["arrays/g0/x_nominal"][:], good.arrays["x_nominal"])
        np.testing.assert_array_equal(f["arrays/g0/time"][:], good.arrays["t"])
        np.testing.assert_array_equal(f["arrays/g0/t_horizon"][:], good.arrays["t_horizon"])
    # once a row is finished the shared values are the group's: a contradiction fails
    bad = dataclasses.replace(good, arrays={**good.arrays, "t_horizon": good.arrays[
        "t_horizon"] + 1.0})
    with StudyStore.open(path, st, sc, options=opts(st, "full")) as store:
        assert store.write([(2, bad, 0.1)]) == [(2, "ok")]
    assert "t_horizon differs" in read_status(path).problems[0][2]


def test_run_report_counts_what_the_store_recorded(tmp_path):
    """A row the store records as failed (it contradicts its group) is counted failed in
    the run's report, not as the status its result came with."""
    from fptmpc.studies.runner import InProcess, run_study
    st = parse_study('[study]\nname = "cnt"\nrepeats = 2\n[base]\nT = 0.2\n', "c.toml")
    sc = st.expand()
    with StudyStore.open(tmp_path / "c.h5", st, sc, options=opts(st, "full")) as store:
        report = run_study(sc, store, InProcess(), run_fn=_nominal_shifted_per_call,
                           batch_size=2, progress_every_s=1e9)
    assert report.counts.get("ok") == 1 and report.counts.get("failed") == 1
    assert read_status(tmp_path / "c.h5").counts["failed"] == 1


@pytest.mark.slow
def test_resume_same_study_refuse_other_study_or_level_overwrite(tmp_path, study, results):
    st, sc = study
    path = tmp_path / "st.h5"
    with StudyStore.open(path, st, sc, options=opts(st, "full")) as store:
        store.write([(0, results[0], 1.0)])
    with StudyStore.open(path, st, sc, options=opts(st, "full")) as store:  # resume
        assert not store.created
        assert store.pending() == list(range(1, len(sc)))
    with pytest.raises(StoreError) as info:
        StudyStore.open(path, st, sc, options=opts(st, "summary"))
    msg = str(info.value)
    assert "store level 'full'" in msg and "--store full" in msg and "--overwrite" not in msg
    other = parse_study(TEXT.replace("T = 0.3", "T = 0.4"), source="other.toml")
    with pytest.raises(StoreError) as info:
        StudyStore.open(path, other, other.expand())
    msg = str(info.value)
    assert "holds a different study" in msg and "other.toml" in msg and "--overwrite" in msg
    with StudyStore.open(path, other, other.expand(), overwrite=True) as store:
        assert store.created and len(store.pending()) == len(sc)
    with h5py.File(path, "r") as f:
        assert f["scenarios/params/T"][0] == 0.4
    with h5py.File(path, "r") as f:
        assert text(f["runs/mode"]).tolist() == ["fresh"]  # the overwrite's history


@pytest.mark.slow
def test_run_history_records_fresh_and_resumed_runs(tmp_path, study, results):
    st, sc = study
    path = tmp_path / "h.h5"
    with StudyStore.open(path, st, sc, options=opts(st, "summary"), command="first") as s:
        s.write([(0, results[0], 1.0), (1, results[1], 1.0)])
    with pytest.raises(RuntimeError):
        with StudyStore.open(path, st, sc, options=opts(st, "summary"), command="second") as s:
            s.write([(2, results[2], 1.0)])
            raise RuntimeError("the run failed")
    with open_reader(path) as f:
        r = f["runs"]
        assert text(r["mode"]).tolist() == ["fresh", "resumed"]
        assert text(r["outcome"]).tolist() == ["finished", "failed"]
        assert r["completed"][:].tolist() == [2, 1]
        assert r["pending_at_start"][:].tolist() == [8, 6]
        assert text(r["command"]).tolist() == ["first", "second"]
        assert all(text(r["end"])) and all(text(r["start"]))
        assert r["pid"][0] == os.getpid() and text(r["python_version"], 0)


def test_non_study_or_garbage_file_is_refused_without_advising_overwrite(tmp_path, study):
    st, sc = study
    path = tmp_path / "x.h5"
    with h5py.File(path, "w") as f:
        f["a"] = 1
    with pytest.raises(StoreError, match="not an fptmpc study file") as info:
        StudyStore.open(path, st, sc)
    assert "--overwrite" not in str(info.value)
    path.write_bytes(os.urandom(30_000))
    with pytest.raises(StoreError, match="is damaged: no HDF5 signature") as info:
        StudyStore.open(path, st, sc)
    assert "--overwrite" not in str(info.value)
    assert not lock_path(path).exists()
    with pytest.raises(StoreError, match="no such file"):
        read_status(tmp_path / "missing.h5")


@pytest.mark.slow
def test_second_writer_is_refused_by_identity_not_path(tmp_path, study, results):
    """The first writer holds the lock of the real file: a second writer through the
    same path or a symlink is refused, naming the first writer's PID, and the first
    run's file stays intact."""
    st, sc = study
    path = tmp_path / "a.h5"
    link = tmp_path / "b.h5"
    with StudyStore.open(path, st, sc) as first:
        link.symlink_to(path)
        for p in (path, link):
            with pytest.raises(StoreError, match="another fptmpc run is writing") as info:
                StudyStore.open(p, st, sc)
            assert f"pid {os.getpid()}" in str(info.value)
        # a concurrent SWMR reader works while the writer is open
        assert read_status(link).counts["pending"] == len(sc)
        first.write([(0, results[0], 0.1)])  # the first writer goes on undisturbed
    assert not lock_path(path).exists()
    assert check_study(path).ok and read_status(path).counts["ok"] == 1


def test_shape_mismatch_is_recorded_as_failed(tmp_path, study, results):
    st, sc = study
    path = tmp_path / "st.h5"
    bad = results[0]
    bad = type(bad)(bad.status, bad.reason, bad.diverged_step,
                    {**bad.arrays, "x_plan": bad.arrays["x_plan"][:, :2]}, bad.metrics)
    with StudyStore.open(path, st, sc) as store:
        store.write([(0, bad, 0.1)])
    with open_reader(path) as f:
        assert text(f["scenarios/status"], 0) == "failed"
        assert "x_plan" in text(f["scenarios/reason"], 0)


def test_scenario_too_large_to_store_is_failed_at_creation(tmp_path):
    """T = 1e6 s (10^9 steps, 72 GB of arrays) is recorded as failed when the file is
    created: no 72 GB datasets, no client crash, and resume moves on."""
    text = ('[study]\nname = "big"\n[[scenario]]\nname = "huge"\nT = 1e6\n'
            '[[scenario]]\nname = "small"\nT = 0.1\n')
    st = parse_study(text, source="big.toml")
    sc = st.expand()
    path = tmp_path / "big.h5"
    with StudyStore.open(path, st, sc, options=opts(st, "full")) as store:
        assert store.pending() == [1]
        store.write([(1, run_scenario(sc[1].config), 0.1)])
    s = read_status(path)
    assert s.to_json() == {"total": 2, "ok": 1, "diverged": 0, "failed": 1, "pending": 0}
    assert s.problems[0][0] == "huge" and "too large to store" in s.problems[0][2]
    assert "--max-scenario-bytes" in s.problems[0][2]
    assert path.stat().st_size < 2_000_000
    with StudyStore.open(path, st, sc, options=opts(st, "full")) as store:
        assert store.pending() == []


def test_failed_open_and_empty_fresh_file_leave_nothing_behind(tmp_path, study):
    st, sc = study
    path = tmp_path / "fresh.h5"
    with pytest.raises(KeyboardInterrupt):
        with StudyStore.open(path, st, sc):
            raise KeyboardInterrupt  # e.g. Ctrl-C before the first result
    assert not path.exists() and not lock_path(path).exists()
    assert list(tmp_path.iterdir()) == []


def test_estimate_scenario_bytes_per_level(study):
    st, sc = study
    cfg = sc[0].config
    full = estimate_scenario_bytes(cfg, opts(st, "full"))
    summ = estimate_scenario_bytes(cfg, opts(st, "summary"))
    met = estimate_scenario_bytes(cfg, opts(st, "metrics"))
    shapes = result_shapes(cfg)
    size = {n: np.dtype(d).itemsize for n, (d, _) in INTEGER_ARRAYS.items()}
    per_row = sum(size.get(n, 8) * int(np.prod(s)) for n, s in shapes.items()
                  if n not in ("t", "t_horizon", "x_nominal"))
    assert full - met == per_row
    assert met < summ < full
    assert estimate_scenario_bytes(cfg, opts(st, "full", float32=True)) < full
    assert estimate_scenario_bytes(cfg) == full


def test_lookup3_matches_hdf5_superblock_checksum(tmp_path, study):
    st, sc = study
    path = tmp_path / "st.h5"
    StudyStore.open(path, st, sc).close()
    head = path.read_bytes()[:48]
    assert head[8] == 3  # superblock version 3: HDF5 1.10 format with SWMR support
    assert _lookup3(head[:44]) == int.from_bytes(head[44:48], "little")
    assert not clear_open_flags(path)  # cleanly closed: nothing to clear


@pytest.mark.slow
@pytest.mark.subprocess
def test_killed_writer_leaves_a_readable_file_that_resumes(tmp_path, study, results):
    """SIGKILL a process holding the SWMR writer: every written row survives, and the
    next StudyStore.open verifies the writer is dead, clears its open-for-write flag and
    resumes."""
    st, sc = study
    path = tmp_path / "st.h5"
    StudyStore.open(path, st, sc, options=opts(st, "full")).close()
    script = textwrap.dedent(f"""
        import dataclasses, sys, time
        from fptmpc.engine.closed_loop import run_scenario
        from fptmpc.studies.spec import parse_study
        from fptmpc.store.writer import StudyStore
        st = parse_study({TEXT!r}, source="st.toml")
        sc = st.expand()
        o = dataclasses.replace(st.store, level="full")
        store = StudyStore.open({str(path)!r}, st, sc, options=o)
        store.write([(i, run_scenario(sc[i].config), 0.5) for i in (0, 2)])
        print("written", flush=True)
        time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "written"
        with pytest.raises(OSError, match="already open for write"):
            h5py.File(path, "r")  # plain (non-SWMR) open refuses a file held for writing
        assert read_status(path).counts["ok"] == 2  # SWMR reader works meanwhile
        link = tmp_path / "link.h5"
        link.symlink_to(path)
        for p in (path, link):  # the live writer in another process, named, by any path
            with pytest.raises(StoreError, match=f"pid {proc.pid}"):
                StudyStore.open(p, st, sc, options=opts(st, "full"))
        assert lock_path(link) == lock_path(path)
        hard = tmp_path / "hard.h5"  # a hard link has its own lock path: the writer is
        os.link(path, hard)          # found by the file's identity (its open inode)
        with pytest.raises(StoreError, match=f"another process is writing this file "
                                             f"\\(pid {proc.pid}"):
            StudyStore.open(hard, st, sc, options=opts(st, "full"))
        hard.unlink()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    time.sleep(0.1)
    assert lock_path(path).exists()  # the dead writer's record stays behind
    with open_reader(path) as f:
        assert list(text(f["scenarios/status"], slice(0, 3))) == ["ok", "pending", "ok"]
    with StudyStore.open(path, st, sc, options=opts(st, "full")) as store:
        assert store.pending() == [1, 3, 4, 5, 6, 7]
    with h5py.File(path, "r") as f:  # closed by us: plain readers work again
        g, r = int(f["scenarios/group"][2]), int(f["scenarios/row"][2])
        np.testing.assert_array_equal(f[f"arrays/g{g}/force"][r], results[2].arrays["force"])
        # the killed run is marked so by the next one, with the 2 rows it finished
        assert text(f["runs/outcome"]).tolist() == ["finished", "killed", "finished"]
        assert f["runs/completed"][1] == 2


def test_schema_doc_names_every_dataset():
    doc = (Path(__file__).resolve().parents[1] / "docs" / "hdf5-schema.md").read_text()
    names = {v.name for level in ("summary", "full") for v in row_variables(level, False, True)}
    for name in sorted(names) + list(METRIC_NAMES) + [
            "scenario", "id", "name", "config_json", "status", "reason", "repeat",
            "diverged_step", "wall_time_s", "group", "row", "scenario_index",
            "study_fingerprint", "axes", "store_level", "time", "step", "horizon",
            "grid_point", "control", "iteration", "eigen_index", "t_horizon", "runs",
            "git_commit", "git_dirty", "pending_at_start", "completed", "outcome"]:
        assert f"`{name}`" in doc, name


@pytest.mark.parametrize("change,word", [({"float32": True}, "float32 = false"),
                                         ({"trajectory_step": 0.1}, "trajectory_step = (none")])
def test_resume_refuses_other_store_options_instead_of_failing_every_row(tmp_path, study,
                                                                        results, change, word):
    """float32 and trajectory_step fix the file's arrays like the level does: a resume
    asking for others is refused (it used to compute every pending row and store it as
    failed, which only --overwrite could undo)."""
    st, sc = study
    path = tmp_path / "opt.h5"
    with StudyStore.open(path, st, sc, options=opts(st, "summary")) as store:
        store.write([(0, results[0], 1.0)])
    with pytest.raises(StoreError) as info:
        StudyStore.open(path, st, sc, options=opts(st, "summary", **change))
    msg = str(info.value)
    assert f"was written with [store] {word}" in msg and "--overwrite" not in msg
    with StudyStore.open(path, st, sc, options=opts(st, "summary")) as store:
        assert store.pending() == list(range(1, len(sc)))  # the same options resume


CERT_TEXT = ('[study]\nname = "cert"\n[base]\nT = 0.3\n[zip]\nN = [6, 8]\n'
             '"solver.certificate" = [true, false]\n')


@pytest.mark.slow
def test_integer_codes_and_left_out_certificate_arrays_read_as_before(tmp_path):
    """solver_status/solver_iterations are integers in the file and float64 (NaN where not
    solved) through the reader; a group without solver.certificate has no certificate
    arrays, which every reader returns as NaN of shape (H,)."""
    st = parse_study(CERT_TEXT, source="cert.toml")
    sc = st.expand()
    res = [run_scenario(s.config) for s in sc]
    path = tmp_path / "cert.h5"
    with StudyStore.open(path, st, sc, options=opts(st, "full")) as store:
        store.write([(s.index, r, 0.1) for s, r in zip(sc, res, strict=True)])
    with h5py.File(path, "r") as f:
        g0, g1 = f["arrays/g0"], f["arrays/g1"]  # N = 6 with the certificate, N = 8 without
        assert g0["solver_status"].dtype == np.int8 and g0["solver_iterations"].dtype == np.int32
        assert "contraction_predicted" in g0 and np.isfinite(g0["contraction_predicted"][0]).any()
        assert "contraction_predicted" not in g1 and "iterations_to_tol" not in g1
    assert check_study(path).ok
    with open_study(path) as study:
        for s, r in zip(sc, res, strict=True):
            scn = study[s.index]
            assert set(scn.keys()) >= set(OPTIONAL_ARRAYS)
            for name in ("solver_status", "solver_iterations", *OPTIONAL_ARRAYS):
                got = scn[name]
                assert got.dtype == np.float64, name
                np.testing.assert_array_equal(got, r.arrays[name], err_msg=name)
        assert np.isnan(r.arrays["contraction_predicted"]).all()  # the N = 8 row: off
        x = study.to_xarray(group=1)
        assert x["contraction_predicted"].shape == (1, r.arrays["solver_status"].size)
        assert np.isnan(x["contraction_predicted"].values).all()
        np.testing.assert_array_equal(x["solver_iterations"].values[0],
                                      r.arrays["solver_iterations"])
