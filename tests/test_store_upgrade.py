"""Schema 1 files: read as they are, converted by `fptmpc upgrade`, refused for resume.

tests/data/schema1_study.h5 was written by the schema 1 writer itself (commit 4e03863,
see tests/data/make_schema1_fixture.py): 8 scenarios, 3 ok, 3 diverged, 2 pending, LZF
compression, ``libver="latest"``, plant parameters named ``exact.m``.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from fptmpc.analysis.reader import open_study
from fptmpc.cli import main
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
    assert "8 scenarios converted to schema 2" in out and "old.schema1.h5" in out
    backup = v1.with_name("old.schema1.h5")
    assert backup.exists() and h5py.File(backup, "r").attrs["schema_version"] == 1
    with h5py.File(v1, "r") as f:
        assert f.attrs["schema_version"] == 2 and f.attrs["upgraded_from_schema"] == 1
        assert "upgraded to schema 2" in f.attrs["history"]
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
        assert st.version == 2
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
    assert "already schema version 2" in capsys.readouterr().out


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
