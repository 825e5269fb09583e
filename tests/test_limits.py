"""Resource limits before work starts (hardening issue, defect 5): oversized studies are
refused from the spec alone, fast, with the numbers and the flag that raises the limit;
no file, no lock and no cluster are made."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from fptmpc.cli import main
from fptmpc.engine.config import config_replace
from fptmpc.engine.presets import paper_scenario
from fptmpc.store.inputs import StoreOptions
from fptmpc.store.writer import estimate_scenario_bytes
from fptmpc.studies.limits import LimitError, Limits, check_limits, parse_bytes, study_size
from fptmpc.studies.spec import parse_study


def run_main(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("text, flag, numbers", [
    ('[study]\nname = "r"\nrepeats = 100000000\n', "--max-scenarios", "100,000,000"),
    ('[study]\nname = "g"\n[grid]\n' + "".join(
        f'"cost.{k}" = [{", ".join(str(1.0 + i) for i in range(10))}]\n'
        for k in ("A_x", "A_u", "alpha_x", "alpha_u", "B_x", "B_u", "M", "B_terminal")),
     "--max-scenarios", "100,000,000"),
    ('[study]\nname = "t"\n[base]\nT = 1e6\n', "--max-scenario-bytes", "GB"),
    ('[study]\nname = "n"\n[base]\nN = 10000000\n', "--max-scenario-bytes", "GB"),
])
def test_oversized_study_is_refused_before_any_work(tmp_path, capsys, text, flag, numbers):
    study = write(tmp_path, text)
    out = tmp_path / "o.h5"
    t0 = time.monotonic()
    rc, stdout, err = run_main(capsys, "run", str(study), "-o", str(out))
    assert time.monotonic() - t0 < 5.0  # no expansion of 10^8 scenarios
    assert rc == 2 and "Traceback" not in err and stdout == ""
    assert flag in err and numbers in err, err
    assert len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == [study]  # no file, no lock


def test_file_size_limit_and_raising_it(tmp_path, capsys):
    text = '[study]\nname = "f"\nrepeats = 200\n[store]\nlevel = "full"\n'
    study = write(tmp_path, text)
    out = tmp_path / "f.h5"
    rc, _, err = run_main(capsys, "run", str(study), "-o", str(out), "--max-file-bytes", "10M")
    assert rc == 2 and "--max-file-bytes" in err and "per scenario at store level 'full'" in err
    st = parse_study(text, "f.toml")
    size = check_limits(st, out, None, Limits(max_file_bytes=10**12))
    per = estimate_scenario_bytes(paper_scenario("fast-loose-sharp"), st.store)
    assert size.mean_file_bytes == pytest.approx(per, rel=0.02)
    assert size.file_bytes == pytest.approx(200 * per, rel=0.02)
    # the same study at the metrics level is small enough
    check_limits(st, out, StoreOptions(level="metrics"), Limits(max_file_bytes=10 * 2**20))


def test_study_size_enumerates_shape_axes_without_expansion():
    text = ('[study]\nname = "z"\n[grid]\n"cost.A_x" = [0.1, 0.05]\n[zip]\nT = [1.0, 10.0]\n'
            'dt = [1e-4, 1e-3]\n[[scenario]]\nname = "a"\nN = 6\n[[scenario]]\nname = "b"\n'
            'N = 8\n')
    st = parse_study(text, "z.toml")
    size = study_size(st, StoreOptions(level="full"))
    assert size.exact and size.n_scenarios == st.n_scenarios() == 8
    configs = [s.config for s in st.expand()]
    from fptmpc.engine.result import result_shapes

    mem = max(sum(8 * int(__import__("math").prod(v)) for v in result_shapes(c).values())
              for c in configs)
    assert size.max_scenario_memory == mem
    mean = sum(estimate_scenario_bytes(c, StoreOptions(level="full"), nominal_per_row=False)
               for c in configs) / len(configs)
    assert size.mean_file_bytes == pytest.approx(mean, rel=0.02)


def test_limits_defaults_and_parse_bytes():
    assert Limits() == Limits(10**6, 10**9, None)
    assert parse_bytes("2G") == 2 * 10**9 and parse_bytes("500M") == 5 * 10**8
    assert parse_bytes("64k") == 64_000 and parse_bytes("1.5e9") == 1_500_000_000
    with pytest.raises(Exception, match="expected a size"):
        parse_bytes("lots")
    st = parse_study('[study]\nname = "ok"\n', "ok.toml")
    check_limits(st, Path("/tmp/ok.h5"))  # the default study passes


def test_store_flag_overrides_the_study_level(tmp_path, capsys):
    cfg = config_replace(paper_scenario("fast-loose-sharp"), {"T": 0.2})
    assert estimate_scenario_bytes(cfg, StoreOptions(level="summary")) < \
        estimate_scenario_bytes(cfg, StoreOptions(level="full"))
    text = '[study]\nname = "lv"\nrepeats = 100\n[store]\nlevel = "full"\n'
    study = write(tmp_path, text)
    rc, _, err = run_main(capsys, "run", str(study), "-o", str(tmp_path / "lv.h5"),
                          "--max-file-bytes", "30M")
    assert rc == 2 and "level 'full'" in err
    with pytest.raises(LimitError):
        check_limits(parse_study(text, "lv.toml"), tmp_path / "lv.h5", None,
                     Limits(max_file_bytes=30 * 10**6))
    check_limits(parse_study(text, "lv.toml"), tmp_path / "lv.h5",
                 StoreOptions(level="summary"), Limits(max_file_bytes=30 * 10**6))
    assert main(["run", "--help"]) == 0
    helptext = capsys.readouterr().out
    for flag in ("--store", "--max-scenarios", "--max-scenario-bytes", "--max-file-bytes"):
        assert flag in helptext
