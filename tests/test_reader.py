"""analysis.reader: schema checks, lookup by name/id/params, lazy array reads.

``write_synthetic_study`` writes a schema-conformant file (docs/hdf5-schema.md)
with values chosen here, so tests can check what the reader returns; the
figure and notebook tests reuse it.
"""

from __future__ import annotations

import hashlib
import io
import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from fptmpc.analysis.reader import open_study
from fptmpc.engine.config import ScenarioConfig, config_replace, config_to_flat
from fptmpc.engine.result import METRIC_NAMES, result_shapes
from fptmpc.engine.status import SolverStatus

PAPER = (
    "fast-loose-sharp", "fast-loose-soft", "fast-strict-sharp", "fast-strict-soft",
    "slow-loose-sharp", "slow-loose-soft", "slow-strict-sharp", "slow-strict-soft",
)
PAPER_AXES = ["controller.A", "cost.A_x", "cost.alpha_x"]
UNITS = {"t": "s", "x_nominal": "m", "x_optimized": "m", "x_realized": "m", "v_realized": "m/s",
         "force": "N", "force_requested": "N", "acc_desired": "m/s^2", "acc_deformed": "m/s^2",
         "acc_realized": "m/s^2",
         "t_horizon": "s", "x_plan": "m", "u_plan": "N", "constraint_residual": "m"}


def paper_changes(name: str) -> dict:
    speed, tol, shape = name.split("-")
    return {"controller.A": -3.0 if speed == "fast" else -0.3,
            "cost.A_x": 0.1 if tol == "loose" else 0.05,
            "cost.alpha_x": 6.0 if shape == "sharp" else 2.0}


def synthetic_arrays(cfg: ScenarioConfig, k: int) -> dict[str, np.ndarray]:
    """Deterministic arrays of the shapes of result_shapes(cfg); ``k`` varies them."""
    shapes = result_shapes(cfg)
    S = cfg.n_steps
    t = np.arange(S + 1) * cfg.dt
    xn = 0.4 * np.sin(5.0 * t)
    xo = xn - (0.05 + 0.01 * k) * np.exp(-2.0 * t)
    xr = xo + 0.002 * np.cos(7.0 * t) * np.exp(-t)
    H, K = shapes["grad_norm"]
    n = shapes["jtj_eigenvalues"][1]
    th = np.arange(H) * cfg.dt_h
    it = np.arange(K)
    grad = (1.0 + 0.1 * k + th[:, None]) * 0.9 ** it[None, :] + 1e-3
    if H > 1:
        grad[1, K // 2:] = np.nan  # a horizon that stopped early (NaN padding)
    ev = 10.0 ** (np.linspace(-4, 2, n)[None, :] + 0.1 * np.sin(th)[:, None] + 0.01 * k)
    a = {
        "t": t, "x_nominal": xn, "x_optimized": xo, "x_realized": xr,
        "v_realized": np.gradient(xr, cfg.dt), "force": 50 * np.sin(5 * t[:-1]),
        "force_requested": 55 * np.sin(5 * t[:-1]),
        "acc_desired": np.cos(t[:-1]), "acc_deformed": np.cos(t[:-1]) + 0.1,
        "acc_realized": np.cos(t[:-1]) - 0.1, "t_horizon": th,
        "x_plan": np.tile(xn[:shapes["x_plan"][1]], (H, 1)),
        "u_plan": np.full(shapes["u_plan"], 10.0 + k), "grad_norm": grad,
        "jtj_eigenvalues": ev, "constraint_residual": np.full(H, 1e-4 * (k + 1)),
        "solver_status": np.full(H, float(SolverStatus.CONVERGED)),
        "solver_iterations": np.full(H, K - 1.0),
        "contraction_predicted": np.full(H, 0.9), "iterations_to_tol": np.full(H, 50.0),
        "contraction_observed": np.full(H, 0.95),
    }
    assert {n: v.shape for n, v in a.items()} == shapes
    return a


def _fixed(strings, dtype) -> np.ndarray:
    """Fixed-length UTF-8 strings as the store writes them (SWMR-compatible)."""
    return np.array([str(s).encode() for s in strings], dtype=dtype)


def write_synthetic_study(path, configs: list[ScenarioConfig], names: list[str], *,
                          axes: list[str], study_name: str = "synthetic",
                          statuses: list[str] | None = None, compression: str = "lzf",
                          results: list | None = None) -> Path:
    """Write a study file following docs/hdf5-schema.md (one group: equal shapes).

    Row ``k`` gets ``synthetic_arrays(cfg_k, k)`` and metric ``m`` = 1000·k + j
    (j = index of m in METRIC_NAMES).  Arrays are chunked one row per chunk.
    ``results`` (engine ScenarioResult per row) replaces the synthetic arrays,
    metrics and statuses by real ones.
    """
    if results is not None:
        statuses = [r.status for r in results]
    S = len(configs)
    statuses = statuses or ["ok"] * S
    sdt = h5py.string_dtype("utf-8", 64)
    with h5py.File(path, "w", libver="latest") as f:
        f.attrs.update(schema="fptmpc-study", schema_version=1, fptmpc_version="0.1.0",
                       numpy_version=np.__version__, numba_version="n/a",
                       h5py_version=h5py.__version__, created="2026-12-13T06:00:00+00:00",
                       study_name=study_name, study_text="[study]\nname = 'synthetic'\n",
                       study_fingerprint="0" * 64, axes=json.dumps(axes))
        sc = f.create_group("scenarios")
        flats = [config_to_flat(c) for c in configs]
        cj = [json.dumps(fl, sort_keys=True) for fl in flats]
        ids = [hashlib.sha1(c.encode()).hexdigest()[:16] for c in cj]
        sc.create_dataset("id", data=_fixed(ids, sdt), dtype=sdt)
        sc.create_dataset("name", data=_fixed(names, sdt), dtype=sdt)
        sc.create_dataset("config_json", data=_fixed(cj, h5py.string_dtype("utf-8", 4096)),
                          dtype=h5py.string_dtype("utf-8", 4096))
        sc.create_dataset("status", data=_fixed(statuses, sdt), dtype=sdt)
        sc.create_dataset("reason", data=_fixed(
            ["" if s == "ok" else f"{s} for a test" for s in statuses], sdt), dtype=sdt)
        sc.create_dataset("repeat", data=np.zeros(S, dtype=np.int64))
        sc.create_dataset("diverged_step", data=np.array(
            [5 if s == "diverged" else -1 for s in statuses], dtype=np.int64))
        sc.create_dataset("wall_time_s", data=np.arange(S) * 0.5)
        sc.create_dataset("group", data=np.zeros(S, dtype=np.int64))
        sc.create_dataset("row", data=np.arange(S, dtype=np.int64))
        params = sc.create_group("params")
        for key in flats[0]:
            vals = [fl[key] for fl in flats]
            if isinstance(vals[0], list):
                params.create_dataset(key, data=_fixed([json.dumps(v) for v in vals], sdt),
                                          dtype=sdt)
            elif isinstance(vals[0], str):
                params.create_dataset(key, data=_fixed(vals, sdt), dtype=sdt)
            else:
                params.create_dataset(key, data=np.array(vals))
        met = sc.create_group("metrics")
        for j, m in enumerate(METRIC_NAMES):
            vals = (1000.0 * np.arange(S) + j if results is None else
                    np.array([r.metrics.get(m, np.nan) for r in results]))
            met.create_dataset(m, data=vals)
        g = f.create_group("arrays/g0")
        g.attrs["n_rows"] = S
        g.create_dataset("scenario_index", data=np.arange(S, dtype=np.int64))
        per_row = ([synthetic_arrays(c, k) for k, c in enumerate(configs)] if results is None
                   else [r.arrays for r in results])
        for name in per_row[0]:
            stacked = np.stack([r[name] for r in per_row])
            ds = g.create_dataset(name, data=stacked, chunks=(1, *stacked.shape[1:]),
                                  compression=compression, shuffle=True, fillvalue=np.nan)
            ds.attrs["units"] = UNITS.get(name, "1")
            ds.attrs["long_name"] = name.replace("_", " ")
    return Path(path)


def paper_configs(T: float = 0.5) -> list[ScenarioConfig]:
    base = ScenarioConfig(T=T)
    return [config_replace(base, {"name": n, **paper_changes(n)}) for n in PAPER]


def write_synthetic_paper_study(path, T: float = 0.5, **kw) -> Path:
    return write_synthetic_study(path, paper_configs(T), list(PAPER), axes=PAPER_AXES,
                                 study_name="paper", **kw)


class CountingFile(io.RawIOBase):
    """Binary file wrapper that counts the bytes HDF5 reads through it."""

    def __init__(self, path):
        self._f = open(path, "rb")  # noqa: SIM115 (closed in close())
        self.bytes_read = 0

    def readinto(self, buf) -> int:
        n = self._f.readinto(buf)
        self.bytes_read += n
        return n

    def seek(self, offset, whence=0):
        return self._f.seek(offset, whence)

    def tell(self):
        return self._f.tell()

    def readable(self):
        return True

    def seekable(self):
        return True

    def close(self):
        self._f.close()
        super().close()


# ---------------------------------------------------------------------------- tests
@pytest.fixture()
def paper_file(tmp_path):
    return write_synthetic_paper_study(tmp_path / "paper.h5")


def test_study_metadata_and_table(paper_file):
    with open_study(paper_file) as st:
        assert len(st) == 8
        assert st.name == "paper"
        assert st.axes == PAPER_AXES
        assert st.names == list(PAPER)
        table = st.table
        keys = list(table)
        assert keys[:3] == ["name", "id", "status"]
        # grid axes come right after the row fields, in the file's axes order
        first_param = min(keys.index(a) for a in PAPER_AXES)
        assert keys[first_param:first_param + 3] == PAPER_AXES
        np.testing.assert_array_equal(table["controller.A"], [-3.0] * 4 + [-0.3] * 4)
        np.testing.assert_array_equal(table["cost.alpha_x"], [6.0, 2.0] * 4)
        np.testing.assert_array_equal(table["rms_force"],
                                      1000.0 * np.arange(8) + METRIC_NAMES.index("rms_force"))
        assert st.varying_params()[:3] == PAPER_AXES
        assert "name" in st.varying_params()  # the config's name field differs per row


def test_scenario_by_name_id_params(paper_file):
    with open_study(paper_file) as st:
        scn = st.scenario("slow-strict-soft")
        assert scn.index == 7 and scn.status == "ok" and scn.reason == ""
        assert scn.params["controller.A"] == -0.3
        assert scn.params["cost.A_x"] == 0.05 and scn.params["cost.alpha_x"] == 2.0
        assert scn.metrics["rms_force"] == 7000.0 + METRIC_NAMES.index("rms_force")
        assert scn.config["T"] == 0.5
        assert scn.scenario_config().cost.A_x == 0.05
        cfg = paper_configs()[7]
        np.testing.assert_array_equal(scn["grad_norm"], synthetic_arrays(cfg, 7)["grad_norm"])
        np.testing.assert_array_equal(scn.x_realized, synthetic_arrays(cfg, 7)["x_realized"])
        assert scn.units("x_realized") == "m" and scn.units("t") == "s"
        assert "scenario_index" not in scn.keys() and "grad_norm" in scn.keys()

        same = st.by_id(scn.id)
        assert same.name == "slow-strict-soft"
        assert st.by_id(scn.id[:10]).index == 7
        assert st.find({"controller.A": -0.3, "cost.A_x": 0.05, "cost.alpha_x": 2.0}).index == 7
        strict = st.select({"cost.A_x": 0.05})
        assert [s.name for s in strict] == [n for n in PAPER if "strict" in n]
        assert [s.index for s in st.select({"controller.A": -3.0}, status="ok")] == [0, 1, 2, 3]
        assert st[0].name == "fast-loose-sharp" and st[-1].name == "slow-strict-soft"
        assert "fast-loose-soft" in st and "nope" not in st


def test_lookup_errors_name_the_problem(paper_file, tmp_path):
    with open_study(paper_file) as st:
        with pytest.raises(KeyError, match="fast-loose-sharpp"):
            st.scenario("fast-loose-sharpp")
        with pytest.raises(ValueError, match="no such column"):
            st.column("cost.nonexistent")
        with pytest.raises(ValueError, match="8 scenarios match"):
            st.find({"N": 6})
        with pytest.raises(KeyError, match="no array of that name"):
            st.scenario("fast-loose-sharp")["x_plannn"]
        with pytest.raises(IndexError):
            st.at(8)
        assert st.scenario(2).name == st.at(2).name  # an int is a row, as in st[2]
        with pytest.raises(TypeError, match=r"^scenario: expected a scenario name or a row"):
            st.scenario(2.0)
    bad = tmp_path / "other.h5"
    with h5py.File(bad, "w") as f:
        f.attrs["schema"] = "something-else"
    with pytest.raises(ValueError, match="not an fptmpc study file"):
        open_study(bad)
    with pytest.raises(ValueError, match="no such study file"):
        open_study(tmp_path / "missing.h5")


def test_pending_rows_read_as_nan(tmp_path):
    cfgs = paper_configs()[:2]
    path = write_synthetic_study(tmp_path / "p.h5", cfgs, ["a", "b"], axes=["controller.A"],
                                 statuses=["ok", "pending"])
    with h5py.File(path, "a") as f:  # what the store leaves for an unfinished row
        for name, ds in f["arrays/g0"].items():
            if name != "scenario_index":
                ds[1] = np.nan
    with open_study(path) as st:
        b = st.scenario("b")
        assert b.status == "pending"
        assert np.isnan(b["x_realized"]).all()
        assert [s.name for s in st.select(status="ok")] == ["a"]


def test_reading_one_scenario_touches_only_its_chunks(tmp_path):
    """10,000 scenarios, one row per chunk: fetching one scenario's arrays reads a
    tiny, bounded number of bytes, independent of where the row is."""
    S = 10_000
    base = ScenarioConfig(T=0.02, dt=1e-3, dt_h=5e-3, N=4,
                          solver=ScenarioConfig().solver.__class__(iterations=9))
    cfgs = [config_replace(base, {"controller.A": -0.3 - 0.001 * i}) for i in range(S)]
    names = [f"big-{i:05d}" for i in range(S)]
    path = write_synthetic_study(tmp_path / "big.h5", cfgs, names, axes=["controller.A"],
                                 study_name="big")
    size = path.stat().st_size
    row_bytes = sum(8 * int(np.prod(s)) for s in result_shapes(base).values())
    assert size > 200 * row_bytes * 10  # the file really is large compared to one row

    for index in (0, 4321, S - 1):
        fobj = CountingFile(path)
        with open_study(fobj) as st:
            opened = fobj.bytes_read
            scn = st.at(index)
            before = fobj.bytes_read
            arrays = {k: scn[k] for k in scn.keys()}
            one_scenario = fobj.bytes_read - before
            total = fobj.bytes_read
        fobj.close()
        np.testing.assert_array_equal(arrays["grad_norm"],
                                      synthetic_arrays(cfgs[index], index)["grad_norm"])
        np.testing.assert_array_equal(arrays["t_horizon"],
                                      synthetic_arrays(cfgs[index], index)["t_horizon"])
        # each of the 21 arrays costs its object header (~0.5 kB), one page of
        # its chunk index (HDF5 fixed-array index: 1024 entries, ~20 kB whatever
        # S is) and its one compressed chunk (< 1 kB): ~21 kB, bounded by 32 KiB
        n_arrays = len(arrays)
        assert n_arrays == len(result_shapes(base)) == 21
        assert one_scenario < n_arrays * 32 * 1024, (index, one_scenario)
        # and the whole session (open, locate, read) is a small fraction of the file
        assert total < size / 40, (index, total, size)
        assert opened < 8192
