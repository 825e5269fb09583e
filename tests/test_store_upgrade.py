"""Schema 1 and 2 files: read as they are, converted by `fptmpc upgrade`; schema 1 is
refused for resume, schema 2 resumes after the upgrade.

tests/data/schema1_study.h5 was written by the schema 1 writer itself (commit 4e03863,
see tests/data/make_schema1_fixture.py): 8 scenarios, 3 ok, 3 diverged, 2 pending, LZF
compression, ``libver="latest"``, plant parameters named ``exact.m``.
tests/data/schema2_full.h5 and schema2_summary.h5 were written by the schema 2 writer
(commit 412a54a, tests/data/make_schema2_fixture.py): the study helpers.PORT_TEXT, 6 of
8 rows finished, fixed-length strings, float64 solver codes, all-NaN certificate arrays.
"""

from __future__ import annotations

import dataclasses
import shutil
import subprocess
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import PORT_TEXT

from fptmpc.analysis.reader import open_study
from fptmpc.cli import main
from fptmpc.engine.closed_loop import run_scenario
from fptmpc.store.health import StoreError
from fptmpc.store.read import check_study, read_status
from fptmpc.store.upgrade import upgrade_file
from fptmpc.store.writer import StudyStore
from fptmpc.studies.spec import parse_study

FIXTURE = Path(__file__).parent / "data" / "schema1_study.h5"
V1_TEXT = ('[study]\nname = "v1"\n[base]\nT = 0.3\n[grid]\nN = [6, 8]\n'
           '"controller.A" = [-3.0, -0.3]\n[zip]\nbound_x = [100.0, 0.001]\n')


@pytest.fixture()
def v1(tmp_path):
    path = tmp_path / "old.h5"
    shutil.copy(FIXTURE, path)
    return path


def test_fixture_is_a_schema1_file(v1):
    with h5py.File(v1, "r") as f:
        assert f.attrs["schema_version"] == 1
        assert f["arrays/g0/t"].compression == "lzf"
        assert "exact.m" in f["scenarios/params"]


def test_schema1_is_read_as_is(v1):
    assert read_status(v1).to_json() == {"total": 8, "ok": 3, "diverged": 3, "failed": 0,
                                          "pending": 2}
    assert check_study(v1).ok
    with open_study(v1) as st:
        assert st.version == 1 and st.level == "full"
        assert "exact.params.m" in st.param_names and "exact.m" not in st.param_names
        scn = st.at(0)
        assert scn["x_realized"].shape == (301,) and scn["t"][1] == pytest.approx(1e-3)
        assert scn.config["exact.params.k"] == 100.0
        df = st.to_dataframe()
        assert list(df["status"].cat.categories) == ["pending", "ok", "diverged", "failed"]
        assert df.loc["v1-00004", "N"] == 8
        assert st.runs == []


@pytest.mark.slow
def test_upgrade_converts_every_value(v1, capsys):
    before = {}
    with open_study(v1) as st:
        for s in st:
            before[s.name] = (s.status, s.reason, s.params, dict(s.metrics),
                              {k: s[k] for k in s.keys()} if s.status != "pending" else {})
    assert main(["upgrade", str(v1)]) == 0
    out = capsys.readouterr().out
    assert "8 scenarios converted to schema 3" in out and "old.schema1.h5" in out
    backup = v1.with_name("old.schema1.h5")
    assert backup.exists() and h5py.File(backup, "r").attrs["schema_version"] == 1
    with h5py.File(v1, "r") as f:
        assert f.attrs["schema_version"] == 3 and f.attrs["upgraded_from_schema"] == 1
        assert "upgraded to schema 3" in f.attrs["history"]
        assert "exact.params.m" in f["scenarios/params"]
        a_x = f["scenarios/params/cost.A_x"].attrs  # described like a fresh file's column
        assert a_x["units"] == "m" and a_x["long_name"].startswith("tracking cost width")
        assert all("units" in ds.attrs for ds in f["scenarios/params"].values()
                   if ds.dtype.kind == "f")
        assert f["arrays/g0/time"].is_scale and f["arrays/g0/x_nominal"].ndim == 1
        for grp in f["arrays"].values():  # no LZF left anywhere
            for ds in grp.values():
                assert ds.compression in (None, "gzip")
    with open_study(v1) as st:
        assert st.version == 3
        for s in st:
            status, reason, params, metrics, arrays = before[s.name]
            assert (s.status, s.reason) == (status, reason)
            assert s.params == params
            now = s.metrics
            np.testing.assert_array_equal([now[m] for m in metrics], list(metrics.values()))
            # schema 1 had no actuator limits: nothing was ever clipped
            if status == "pending":
                assert np.isnan(now["saturation_fraction"])
            else:
                assert now["saturation_fraction"] == 0.0
            for k, v in arrays.items():
                np.testing.assert_array_equal(s[k], v, err_msg=k)
    assert check_study(v1).ok
    assert main(["upgrade", str(v1)]) == 0  # a current file: said so, nothing to do
    assert "already schema version 3" in capsys.readouterr().out


def test_upgrade_into_another_file_leaves_the_original(v1, tmp_path):
    out = tmp_path / "new.h5"
    rep = upgrade_file(v1, output=out)
    assert rep["rows"] == 8 and rep["backup"] == ""
    assert h5py.File(v1, "r").attrs["schema_version"] == 1
    import netCDF4

    with netCDF4.Dataset(out) as d:  # the upgraded file is netCDF-readable
        assert d["scenarios"].dimensions["scenario"].size == 8


def test_resuming_a_schema1_file_says_upgrade(v1):
    st = parse_study(V1_TEXT, source="v1.toml")
    with pytest.raises(StoreError, match="fptmpc upgrade") as info:
        StudyStore.open(v1, st, st.expand())
    assert "--overwrite" not in str(info.value)


FIXTURE_V2 = {level: Path(__file__).parent / "data" / f"schema2_{level}.h5"
              for level in ("full", "summary")}


def _everything(path: Path) -> dict:
    """What the readers give for a study file: the table, every row's fields, params,
    config, metrics and arrays, each group as xarray, the run record, status and check."""
    out: dict = {"status": read_status(path).to_json(), "check": check_study(path).ok}
    with open_study(path) as st:
        df = st.to_dataframe()
        out["df"] = df
        out["units"] = {k: v for k, v in df.attrs["units"].items() if k != "cost.w"}
        out["table"] = st.to_xarray().load()
        for s in st:
            out[s.name] = (s.status, s.reason, s.params, s.config, s.metrics,
                           {k: s[k] for k in s.keys()}, {k: s.units(k) for k in s.keys()})
        for g in range(len(st.file.get("arrays", {}))):
            out[f"g{g}"] = st.to_xarray(group=g).load()
        out["runs"] = [{k: v for k, v in r.items() if k not in ("end",)} for r in st.runs]
    return out


def _same(a, b, where=""):
    import pandas as pd
    import xarray as xr

    if isinstance(a, dict):
        assert set(a) == set(b), (where, set(a) ^ set(b))
        for k in a:
            _same(a[k], b[k], f"{where}/{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{i}]")
    elif isinstance(a, pd.DataFrame):
        pd.testing.assert_frame_equal(a, b, obj=where)
    elif isinstance(a, xr.Dataset):
        assert set(a.variables) == set(b.variables), (where, set(a.variables) ^ set(b.variables))
        for v in a.variables:
            assert a[v].dims == b[v].dims and a[v].dtype == b[v].dtype, (where, v)
            np.testing.assert_array_equal(a[v].values, b[v].values, err_msg=f"{where}/{v}")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, where
        np.testing.assert_array_equal(a, b, err_msg=where)
    elif isinstance(a, float) and np.isnan(a):
        assert isinstance(b, float) and np.isnan(b), where
    else:
        assert type(a) is type(b) and a == b, (where, a, b)


@pytest.mark.slow
@pytest.mark.parametrize("level", ["full", "summary"])
def test_schema2_upgrade_keeps_every_value_and_the_file_resumes(tmp_path, level, capsys):
    path = tmp_path / "port.h5"
    shutil.copy(FIXTURE_V2[level], path)
    before = _everything(path)
    assert before["status"]["pending"] == 2
    assert main(["upgrade", str(path)]) == 0
    assert "8 scenarios converted to schema 3" in capsys.readouterr().out
    backup = path.with_name("port.schema2.h5")
    assert h5py.File(backup, "r").attrs["schema_version"] == 2
    with h5py.File(path, "r") as f:
        assert f.attrs["schema_version"] == 3 and f.attrs["upgraded_from_schema"] == 2
        assert f.attrs["Conventions"] == "CF-1.8"
        assert f["scenarios/status"].dtype == np.dtype("S1")  # char arrays now
        assert f["arrays/g0/solver_status"].dtype == np.int8
        assert "contraction_predicted" not in f["arrays/g0"]
        assert f["scenarios/params/cost.w"].attrs["units"] == "m"
    _same(before, _everything(path))  # every reader gives what it gave before
    for tool in ("ncdump", "nccopy"):
        if shutil.which(tool):
            args = [tool, str(path)] + ([str(tmp_path / "c.nc")] if tool == "nccopy" else [])
            assert subprocess.run(args, capture_output=True, timeout=120).returncode == 0
    # a second upgrade of the original's copy never replaces the first backup
    shutil.copy(backup, path)
    assert upgrade_file(path)["backup"].endswith("port.schema2-2.h5")
    # the upgraded file resumes: the 2 pending rows are computed, the rest kept
    st = parse_study(PORT_TEXT, source="port.toml")
    sc = st.expand()
    opts = dataclasses.replace(st.store, level=level)
    with StudyStore.open(path, st, sc, options=opts) as store:
        assert store.pending() == [6, 7]
        store.write([(i, run_scenario(sc[i].config), 0.1) for i in (6, 7)])
    assert read_status(path).to_json()["pending"] == 0 and check_study(path).ok
    with open_study(path) as study:
        assert [r["mode"] for r in study.runs] == ["fresh", "resumed"]
        assert study[0].params == before["port-00000"][2]


def test_resuming_a_schema2_file_says_upgrade(tmp_path):
    path = tmp_path / "port.h5"
    shutil.copy(FIXTURE_V2["summary"], path)
    st = parse_study(PORT_TEXT, source="port.toml")
    opts = dataclasses.replace(st.store, level="summary")
    with pytest.raises(StoreError, match="schema version 2; convert it with `fptmpc "
                                         "upgrade") as info:
        StudyStore.open(path, st, st.expand(), options=opts)
    assert "\n" not in str(info.value) and "--overwrite" not in str(info.value)
    assert h5py.File(path, "r").attrs["schema_version"] == 2  # left as it was
