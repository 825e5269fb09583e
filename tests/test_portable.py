"""Study files every HDF5/netCDF tool reads: each dataset of a real study file, at each
store level, read back by the netCDF4 library (which links its own HDF5 build) and by
xarray with the netcdf4 and h5netcdf engines, with named dimensions, coordinates and
units; HDF5 1.10 file format and deflate/shuffle as the only filters; per-scenario size
of a real 10 s paper scenario against the targets."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
from pathlib import Path

import h5py
import netCDF4
import numpy as np
import pytest
import xarray as xr
from helpers import PORT_TEXT

from fptmpc.engine.closed_loop import run_scenario
from fptmpc.engine.presets import PAPER_SCENARIOS, paper_scenario
from fptmpc.store.writer import StudyStore
from fptmpc.studies.spec import parse_study

ROOT = Path(__file__).resolve().parents[1]
LEVELS = ("metrics", "summary", "full")
def nc_groups(ds: netCDF4.Dataset, prefix: str = "") -> dict[str, netCDF4.Group]:
    out = {prefix or "/": ds}
    for name, g in ds.groups.items():
        out.update(nc_groups(g, f"{prefix}/{name}"))
    return out


@pytest.mark.parametrize("level", LEVELS)
@pytest.mark.slow
@pytest.mark.subprocess
def test_hdf5_format_and_filters_every_build_has(port_files, level):
    with h5py.File(port_files[level], "r") as f:

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                assert obj.compression in (None, "gzip"), name
                filters = obj.id.get_create_plist().get_nfilters()
                ids = {obj.id.get_create_plist().get_filter(i)[0] for i in range(filters)}
                assert ids <= {h5py.h5z.FILTER_DEFLATE, h5py.h5z.FILTER_SHUFFLE}, name

        f.visititems(visit)
    assert port_files[level].read_bytes()[8] == 3  # superblock 3: 1.10 format, SWMR-capable
    for tool in ("h5dump", "h5ls", "h5stat"):  # the command-line tools, where installed
        if shutil.which(tool):
            args = {"h5dump": ["-H"], "h5ls": ["-r"], "h5stat": []}[tool]
            res = subprocess.run([tool, *args, str(port_files[level])], capture_output=True,
                                 text=True, timeout=60)
            assert res.returncode == 0 and "ERROR" not in res.stdout + res.stderr, tool


@pytest.mark.parametrize("level", LEVELS)
def test_netcdf4_library_reads_every_variable_with_dimensions_and_units(port_files, level):
    with netCDF4.Dataset(port_files[level]) as ds:
        groups = nc_groups(ds)
        expect = {"/", "/scenarios", "/scenarios/params", "/scenarios/metrics", "/runs"}
        if level != "metrics":
            expect |= {"/arrays", "/arrays/g0", "/arrays/g1"}
        assert set(groups) == expect
        n_vars = 0
        for gname, grp in groups.items():
            for vname, var in grp.variables.items():
                data = var[:]
                n_vars += 1
                assert "long_name" in var.ncattrs(), (gname, vname)
                assert all(not d.startswith("phony_dim") for d in var.dimensions)
                if var.dtype is not str:
                    assert "units" in var.ncattrs(), (gname, vname)
                if vname in grp.dimensions:  # a coordinate variable
                    assert var.dimensions == (vname,)
                assert np.shape(data) == var.shape
        sc = groups["/scenarios"]
        assert list(sc["scenario"][:])[:2] == ["port-00000", "port-00001"]
        assert sc["status"][:].tolist()[:6] == ["ok", "diverged"] * 3
        assert groups["/scenarios/params"]["cost.A_x"].units == "m"
        assert groups["/scenarios/metrics"]["rms_force"].units == "N"
        if level != "metrics":
            g = groups["/arrays/g0"]
            assert g["x_realized"].dimensions == ("scenario", "time")
            assert g["x_realized"].units == "m" and g["time"].units == "s"
        assert n_vars > 80


@pytest.mark.parametrize("engine", ["netcdf4", "h5netcdf"])
@pytest.mark.parametrize("level", LEVELS)
@pytest.mark.slow
def test_xarray_opens_every_group_with_named_dims_coords_units(port_files, level, engine):
    path = port_files[level]
    groups = ["scenarios", "scenarios/params", "scenarios/metrics", "runs"]
    if level != "metrics":
        groups += ["arrays/g0", "arrays/g1"]
    for g in groups:
        ds = xr.open_dataset(path, group=g, engine=engine)
        assert not [d for d in ds.dims if str(d).startswith("phony_dim")], (g, ds.dims)
        for name, var in ds.variables.items():
            assert "long_name" in var.attrs, (g, name)
        if g != "runs":
            assert "scenario" in ds.coords
            first = ds.sel(scenario="port-00000" if g != "arrays/g1" else "port-00004")
            assert first.sizes.get("scenario") is None
        ds.close()
    tab = xr.open_dataset(path, group="scenarios/params", engine=engine)
    assert float(tab.sel(scenario="port-00003")["controller.A"]) == -0.3
    assert tab["cost.A_x"].attrs["units"] == "m"
    tab.close()
    if level != "metrics":
        arr = xr.open_dataset(path, group="arrays/g0", engine=engine)
        assert arr["x_realized"].dims == ("scenario", "time")
        assert arr["time"].attrs["units"] == "s" and arr["x_realized"].attrs["units"] == "m"
        assert "t_horizon" in arr.coords  # CF auxiliary coordinate of horizon variables
        k = 1 if level == "full" else 50
        want = run_scenario(parse_study(PORT_TEXT, "p").expand()[0].config).arrays["x_realized"]
        np.testing.assert_array_equal(arr.sel(scenario="port-00000")["x_realized"].values,
                                      want[::k])
        arr.close()
    tree = xr.open_datatree(path, engine=engine)
    assert float(tree["scenarios/metrics"].sel(scenario="port-00000")["rms_force"]) > 0


@pytest.mark.parametrize("level, target", [("summary", 100e3), ("full", 850e3)])
def test_size_per_real_10_s_paper_scenario(tmp_path, level, target):
    """File bytes per scenario of the 8 paper scenarios (T = 10 s, real results) stored at
    ``level``: (file after writing - empty file) / 8."""
    text = (ROOT / "studies" / "paper.toml").read_text()
    st = parse_study(text, source="paper.toml")
    sc = st.expand()
    assert [s.name for s in sc] == list(PAPER_SCENARIOS)
    results = _paper_results()
    path = tmp_path / f"{level}.h5"
    with StudyStore.open(path, st, sc, options=dataclasses.replace(st.store, level=level)) \
            as store:
        empty = os.path.getsize(path)
        store.write([(i, results[i], 0.1) for i in range(8)])
    per = (path.stat().st_size - empty) / 8
    assert per <= target, per
    if level == "summary":
        assert per > 5e3  # really holds the sampled trajectories


_RESULTS: list = []


def _paper_results() -> list:
    if not _RESULTS:
        _RESULTS.extend(run_scenario(paper_scenario(n)) for n in PAPER_SCENARIOS)
    return _RESULTS


@pytest.mark.parametrize("level", LEVELS)
def test_ncdump_reads_the_header(port_files, level):
    """netCDF-C's ncdump lists every group, variable and attribute (where installed:
    Debian's netcdf-bin)."""
    if not shutil.which("ncdump"):
        pytest.skip("ncdump is not installed (apt-get install netcdf-bin)")
    res = subprocess.run(["ncdump", "-h", str(port_files[level])], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    assert "group: scenarios" in res.stdout


@pytest.mark.xfail(strict=False, reason="netCDF-C 4.9.0 (Debian 12) crashes on fixed-length "
                   "string variables (status, reason, config_json, /runs); fixed in 4.9.1. "
                   "Issue 24: the string layout is still to change")
def test_ncdump_reads_every_value(port_files):
    if not shutil.which("ncdump"):
        pytest.skip("ncdump is not installed (apt-get install netcdf-bin)")
    res = subprocess.run(["ncdump", str(port_files["full"])], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr[-300:]
