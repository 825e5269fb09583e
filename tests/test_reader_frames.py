"""The analysis side of schema 2: the scenario table as a pandas DataFrame and as an
xarray Dataset, reading without numba, level-aware array access."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pandas as pd
import pytest
from helpers import PORT_TEXT

from fptmpc.analysis.reader import LevelError, open_study
from fptmpc.engine.result import METRIC_NAMES
from fptmpc.store.read import text


@pytest.mark.slow
def test_dataframe_equals_the_stored_columns(port_files):
    path = port_files["summary"]
    with open_study(path) as st:
        df = st.to_dataframe()
    with h5py.File(path, "r") as f:
        sc = f["scenarios"]
        names = list(text(sc["name"]))
        assert list(df.index) == names and df.index.name == "scenario"
        assert isinstance(df["status"].dtype, pd.CategoricalDtype)
        assert list(df["status"].cat.categories) == ["pending", "ok", "diverged", "failed"]
        assert df["status"].astype(str).tolist() == list(text(sc["status"]))
        assert df["reason"].tolist() == list(text(sc["reason"]))
        for p, ds in sc["params"].items():
            if p in ("scenario", "name"):  # the coordinate; the config name = the index
                continue
            col = df[p].to_numpy()
            want = text(ds) if h5py.check_string_dtype(ds.dtype) else ds[:]
            if "flag_meanings" in ds.attrs:
                want = want.astype(bool)
            np.testing.assert_array_equal(col, want, err_msg=p)
        for m in METRIC_NAMES:
            col = "metrics.wall_time_s" if m == "wall_time_s" else m
            np.testing.assert_array_equal(df[col].to_numpy(), sc[f"metrics/{m}"][:])
        np.testing.assert_array_equal(df["wall_time_s"].to_numpy(), sc["wall_time_s"][:])
    assert df.attrs["units"]["cost.A_x"] == "m" and df.attrs["units"]["rms_force"] == "N"
    assert df.loc["port-00002", "N"] == 6 and df.loc["port-00004", "N"] == 8
    assert (df["status"] == "pending").sum() == 2
    assert df.groupby("N", observed=True)["rms_force"].count().to_dict() == {6: 2, 8: 1}


def test_to_xarray_selects_one_scenario_by_name(port_files):
    with open_study(port_files["full"]) as st:
        tab = st.to_xarray()
        one = tab.sel(scenario="port-00003")
        assert str(one["status"].values) == "diverged"
        assert float(one["controller.A"]) == -0.3 and tab["cost.A_x"].attrs["units"] == "m"
        arr = st.to_xarray(group=1)
        assert list(arr["scenario"].values) == ["port-00004", "port-00005", "port-00006",
                                                "port-00007"]
        # each group scenario names its row of the table (the file's /scenarios rows)
        assert arr["scenario_index"].dims == ("scenario",)
        assert [st.names[i] for i in arr["scenario_index"].values] == list(
            arr["scenario"].values)
        row = arr.sel(scenario="port-00004")
        scn = st.scenario("port-00004")
        np.testing.assert_array_equal(row["x_realized"].values, scn["x_realized"])
        np.testing.assert_array_equal(row["grad_norm"].values, scn["grad_norm"])
        np.testing.assert_array_equal(arr["time"].values, scn["t"])
        assert arr["x_realized"].dims == ("scenario", "time")
        assert arr["grad_norm"].dims == ("scenario", "horizon", "iteration")
        assert arr["x_realized"].attrs["units"] == "m"
        assert float(row["metrics.rms_force"]) == scn.metrics["rms_force"]
        with pytest.raises(ValueError, match="no array group 5"):
            st.to_xarray(group=5)


def test_levels_say_what_they_lack(port_files):
    with open_study(port_files["summary"]) as st:
        scn = st.scenario("port-00000")
        assert st.level == "summary" and scn["x_realized"].shape == (7,)
        assert scn["final_grad_norm"].shape == (6,) and scn["t"][1] == pytest.approx(0.05)
        with pytest.raises(LevelError, match="store level 'full'.*--store full"):
            scn["grad_norm"]
    with open_study(port_files["metrics"]) as st:
        scn = st.scenario("port-00000")
        assert scn.keys() == []
        with pytest.raises(LevelError, match="the table only"):
            scn["x_realized"]
        assert st.to_dataframe().shape[0] == 8


@pytest.mark.slow
@pytest.mark.subprocess
def test_reading_the_table_and_status_import_no_numba(port_files):
    """``open_study(...).to_dataframe()`` and ``fptmpc status`` never load numba or the
    engine (the reader and the status command stay fast)."""
    script = textwrap.dedent(f"""
        import json, sys, time
        t0 = time.perf_counter()
        from fptmpc.analysis import open_study
        df = open_study({str(port_files['summary'])!r}).to_dataframe()
        engine_after_table = "fptmpc.engine" in sys.modules
        from fptmpc.cli import main
        rc = main(["status", {str(port_files['summary'])!r}])
        print(json.dumps({{"rows": len(df), "rc": rc, "numba": "numba" in sys.modules,
                          "engine": engine_after_table,
                          "kernels": "fptmpc.engine.models" in sys.modules}}))
    """)
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out == {"rows": 8, "rc": 0, "numba": False, "engine": False, "kernels": False}


def test_run_history_and_record_are_readable(port_files):
    with open_study(port_files["full"]) as st:
        (run,) = st.runs
        assert run["mode"] == "fresh" and run["outcome"] == "finished"
        assert run["completed"] == 6 and run["pending_at_start"] == 8
        assert run["python_version"] == sys.version.split()[0]
        assert st.attrs["hdf5_version"] == h5py.version.hdf5_version
        assert st.attrs["study_text"] == PORT_TEXT


@pytest.mark.slow
@pytest.mark.subprocess
def test_open_study_reads_a_file_while_a_run_writes_it(tmp_path):
    """SWMR: a writer in another process adds rows; open_study sees them (table and
    arrays) while the writer is still open, and status counts agree."""
    import pickle

    from helpers import PORT_TEXT as PORT

    from fptmpc.engine.closed_loop import run_scenario
    from fptmpc.store.read import read_status
    from fptmpc.studies.spec import parse_study

    st = parse_study(PORT, source="port.toml")
    res = run_scenario(st.expand()[0].config)
    saved = tmp_path / "r.pkl"
    saved.write_bytes(pickle.dumps(res))
    path = tmp_path / "live.h5"
    script = textwrap.dedent(f"""
        import pickle, sys
        from fptmpc.studies.spec import parse_study
        from fptmpc.store.writer import StudyStore
        st = parse_study({PORT!r}, source="port.toml")
        sc = st.expand()
        res = pickle.loads(open({str(saved)!r}, "rb").read())
        with StudyStore.open({str(path)!r}, st, sc) as store:
            for i in (0, 2):
                store.write([(i, res, 0.1)])
                print("wrote", i, flush=True)
                sys.stdin.readline()
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        seen = []
        for _ in (0, 2):
            assert proc.stdout.readline().startswith("wrote")
            with open_study(path) as study:
                df = study.to_dataframe()
                seen.append(int((df["status"] == "ok").sum()))
                np.testing.assert_array_equal(study.at(0)["x_realized"],
                                              res.arrays["x_realized"][::50])
            assert read_status(path).counts["ok"] == seen[-1]
            proc.stdin.write("\n")
            proc.stdin.flush()
        assert seen == [1, 2]
        assert proc.wait(timeout=60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
