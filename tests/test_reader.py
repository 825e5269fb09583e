"""analysis.reader: schema checks, lookup by name/id/params, lazy array reads.

``write_synthetic_study`` writes a schema-conformant file (docs/hdf5-schema.md)
with values chosen there, so tests can check what the reader returns; the
figure and notebook tests use it too.
"""

from __future__ import annotations

import io

import h5py
import numpy as np
import pytest
from helpers import (
    PAPER,
    PAPER_AXES,
    paper_configs,
    synthetic_arrays,
    write_synthetic_paper_study,
    write_synthetic_study,
)

from fptmpc.analysis.reader import open_study
from fptmpc.engine.config import ScenarioConfig, config_replace
from fptmpc.engine.result import METRIC_NAMES, result_shapes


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


@pytest.mark.slow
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
