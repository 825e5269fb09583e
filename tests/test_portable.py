"""Study files every HDF5/netCDF tool reads: each dataset of a real study file, at each
store level, read back by the netCDF4 library (which links its own HDF5 build) and by
xarray with the netcdf4 and h5netcdf engines, with named dimensions, coordinates and
units; the netCDF-C tools (ncdump, nccopy) read every value; CF-1.8 attributes (checked
by cfchecker where it is installed); HDF5 1.10 file format and deflate/shuffle as the
only filters; per-scenario size of a real 10 s paper scenario against the targets."""

from __future__ import annotations

import dataclasses
import importlib.util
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
from fptmpc.store.format import TIME_UNITS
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


@pytest.mark.slow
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
                char = var.dtype == np.dtype("S1")  # text: a char array (rows, strlen<w>)
                if char:
                    assert var.dimensions[-1].startswith("strlen"), (gname, vname)
                    assert var.getncattr("_Encoding") == "utf-8"
                    assert np.shape(data) == var.shape[:-1]  # read as one str per row
                else:
                    assert np.shape(data) == var.shape
                if var.dtype is not str and not char:
                    assert "units" in var.ncattrs(), (gname, vname)
                if vname in grp.dimensions:  # a coordinate variable
                    assert var.dimensions == (vname,)
        sc = groups["/scenarios"]
        assert list(sc["scenario"][:])[:2] == ["port-00000", "port-00001"]
        assert sc["status"][:].tolist() == ["ok", "diverged"] * 3 + ["pending"] * 2
        assert sc["name"][:].tolist()[:1] == ["port-00000"]
        assert groups["/runs"]["outcome"][:].tolist() == ["finished"]
        assert groups["/scenarios/params"]["cost.A_x"].units == "m"
        assert groups["/scenarios/metrics"]["rms_force"].units == "N"
        if level != "metrics":
            g = groups["/arrays/g0"]
            assert g["x_realized"].dimensions == ("scenario", "time")
            assert g["x_realized"].units == "m" and g["time"].units == TIME_UNITS
            assert g["solver_status"].dtype == np.int8  # integer codes as integers
            assert g["solver_iterations"].dtype == np.int32
            assert "contraction_predicted" not in g.variables  # no certificate: left out
        assert n_vars > 70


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
        assert arr["x_realized"].attrs["units"] == "m"
        # CF time: xarray decodes it to datetimes from the epoch (the scenario's start)
        since = (arr["time"].values - np.datetime64("1970-01-01")) / np.timedelta64(1, "s")
        k = 1 if level == "full" else 50
        np.testing.assert_allclose(since, np.arange(arr.sizes["time"]) * k * 1e-3)
        raw = xr.open_dataset(path, group="arrays/g0", engine=engine, decode_times=False)
        assert raw["time"].attrs["units"] == TIME_UNITS
        raw.close()
        assert "t_horizon" in arr.coords  # CF auxiliary coordinate of horizon variables
        want = run_scenario(parse_study(PORT_TEXT, "p").expand()[0].config).arrays["x_realized"]
        np.testing.assert_array_equal(arr.sel(scenario="port-00000")["x_realized"].values,
                                      want[::k])
        arr.close()
    tree = xr.open_datatree(path, engine=engine)
    assert float(tree["scenarios/metrics"].sel(scenario="port-00000")["rms_force"]) > 0


@pytest.mark.slow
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


def _need(tool: str) -> None:
    if not shutil.which(tool):
        pytest.skip(f"{tool} is not installed (apt-get install netcdf-bin)")


@pytest.mark.parametrize("level", LEVELS)
@pytest.mark.subprocess
def test_ncdump_reads_the_header(port_files, level):
    """netCDF-C's ncdump lists every group, variable and attribute (where installed:
    Debian's netcdf-bin)."""
    _need("ncdump")
    res = subprocess.run(["ncdump", "-h", str(port_files[level])], capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert "group: scenarios" in res.stdout
    assert ":Conventions = \"CF-1.8\"" in res.stdout


@pytest.mark.parametrize("level", LEVELS)
@pytest.mark.slow
@pytest.mark.subprocess
def test_ncdump_and_nccopy_read_every_value(port_files, level, tmp_path):
    """netCDF-C (4.9.0 on Debian 12 crashed on the fixed-length strings of schema 2) reads
    the whole file: ncdump prints every value, nccopy copies it to a netCDF-4 file whose
    text columns read back as the study's."""
    _need("ncdump")
    _need("nccopy")
    path = port_files[level]
    res = subprocess.run(["ncdump", str(path)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-300:]
    assert '"port-00000"' in res.stdout and '"diverged"' in res.stdout
    out = tmp_path / "copy.nc"
    res = subprocess.run(["nccopy", str(path), str(out)], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr[-300:]
    with netCDF4.Dataset(out) as ds:
        assert ds["scenarios/status"][:].tolist()[:2] == ["ok", "diverged"]
        assert ds["scenarios/params"]["cost.A_x"].units == "m"


@pytest.mark.parametrize("level", ["summary", "full"])
def test_cf_attributes(port_files, level):
    """CF-1.8 metadata: Conventions, the time coordinates (standard_name time, axis T,
    seconds since the scenario start written against the epoch), real units ("1" for
    dimensionless; cost.w, which softens both the tracking and the effort term, in the
    tracking term's unit with a comment saying so)."""
    with h5py.File(port_files[level], "r") as f:
        assert f.attrs["Conventions"] == "CF-1.8"
        g = f["arrays/g0"]
        for name in ("time", "step"):
            a = g[name].attrs
            assert (a["standard_name"], a["axis"], a["units"]) == ("time", "T", TIME_UNITS)
            assert a["calendar"] == "proleptic_gregorian"
        assert g["t_horizon"].attrs["standard_name"] == "time" and \
            "axis" not in g["t_horizon"].attrs  # an auxiliary coordinate
        w = f["scenarios/params/cost.w"].attrs
        assert w["units"] == "m" and "effort term" in w["comment"]
        assert f["scenarios/params/N"].attrs["units"] == "1"
        assert g["grad_norm" if level == "full" else "final_grad_norm"].attrs["units"] == "1"

        def visit(name, obj):
            units = obj.attrs.get("units") if isinstance(obj, h5py.Dataset) else None
            assert units is None or (units and " or " not in units and units != "-"), name

        f.visititems(visit)


_CF_TABLES = {  # the entries of the CF tables this file needs (cfchecker fetches the
    # tables from the web otherwise): the standard name "time"
    "names.xml": '<?xml version="1.0"?><standard_name_table><version_number>84'
                 '</version_number><last_modified>2024-01-19T00:00:00Z</last_modified>'
                 '<entry id="time"><canonical_units>s</canonical_units><description>time'
                 '</description></entry></standard_name_table>',
    "areas.xml": '<?xml version="1.0"?><area_type_table><version_number>10</version_number>'
                 '<date>2024-01-01</date><entry id="land"><description>land</description>'
                 '</entry></area_type_table>',
    "regions.xml": '<?xml version="1.0"?><standardized_region_list><version_number>4'
                   '</version_number><date>2024-01-01</date><entry id="global"><description>'
                   'global</description></entry></standardized_region_list>',
}
#: the variable types cfchecker 4.1 accepts (it rejects int64 and netCDF-4 strings,
#: which CF-1.8 allows; the table's int64 columns and text are left out of its check)
_CF_CHECKED = {np.dtype(t) for t in ("i1", "i2", "i4", "f4", "f8")}


def _flatten(src: Path, group: str, out: Path) -> None:
    """Group ``group`` of ``src`` as the root group of netCDF file ``out`` (cfchecker checks
    only the root group), with the root attributes and the numeric variables."""
    with netCDF4.Dataset(src) as ds, netCDF4.Dataset(out, "w") as dst:
        dst.setncatts({k: ds.getncattr(k) for k in ds.ncattrs()})
        g = ds[group]
        for name, v in g.variables.items():
            if v.dtype not in _CF_CHECKED:
                continue
            for dname, dim in zip(v.dimensions, v.get_dims(), strict=True):
                if dname not in dst.dimensions:
                    dst.createDimension(dname, len(dim))
            v.set_auto_maskandscale(False)
            fill = v.getncattr("_FillValue") if "_FillValue" in v.ncattrs() else None
            nv = dst.createVariable(name, v.datatype, v.dimensions, fill_value=fill)
            nv.set_auto_maskandscale(False)
            nv.setncatts({k: v.getncattr(k) for k in v.ncattrs()
                          if k not in ("_FillValue", "DIMENSION_LABELS")})
            nv[:] = v[:]


@pytest.mark.slow
@pytest.mark.subprocess
def test_cfchecker_finds_no_errors(port_files, tmp_path):
    """cfchecker (CF-1.8) reports no errors for the time coordinates and units of a small
    study file: its array groups and the metric table, each checked as a root group.

    Runs where cfchecker is installed: ``importlib.util.find_spec("cfchecker")`` decides,
    so an environment that has it (CI installs it with its udunits2 library where apt-get
    is available, .ci/run) fails here if it does not run cleanly; elsewhere the test is
    skipped.  cfchecker is not a test dependency because it needs the udunits2 system
    library (apt-get install libudunits2-0) at import time."""
    if importlib.util.find_spec("cfchecker") is None:
        pytest.skip("cfchecker is not installed (pip install cfchecker; it needs "
                    "apt-get install libudunits2-0)")
    import sys

    for name, xml in _CF_TABLES.items():
        (tmp_path / name).write_text(xml)
    for group in ("arrays/g0", "arrays/g1", "scenarios/metrics"):
        out = tmp_path / (group.replace("/", "_") + ".nc")
        _flatten(port_files["summary"], group, out)
        res = subprocess.run(
            [sys.executable, "-m", "cfchecker.cfchecks", "-v", "1.8",
             "-s", str(tmp_path / "names.xml"), "-a", str(tmp_path / "areas.xml"),
             "-r", str(tmp_path / "regions.xml"), str(out)],
            capture_output=True, text=True, timeout=300)
        assert "ERRORS detected: 0" in res.stdout, (group, res.stdout[-2000:],
                                                    res.stderr[-1000:])
        assert "FATAL" not in res.stdout, res.stdout[-1000:]
        if group.startswith("arrays"):
            assert "Checking variable: time" in res.stdout
