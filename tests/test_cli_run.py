"""`fptmpc run` / `fptmpc status` end to end: exit codes, a SIGKILLed run that resumes
without recomputing, `status` on a file that another process is writing, --figures."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fptmpc.analysis.reader import open_study
from fptmpc.analysis.tables import summary_markdown
from fptmpc.cli import build_parser, main
from fptmpc.engine.presets import PAPER_SCENARIOS
from fptmpc.store.read import open_reader, read_status, text
from fptmpc.store.writer import StudyStore
from fptmpc.studies.spec import parse_study

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "fptmpc.cli"]


def run_main(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


# --------------------------------------------------------------------------- bad input


def test_bad_study_file_exits_2_with_one_line_message(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[study]\nname = "b"\n[grid]\n"cost.Ax" = [0.1]\n')
    rc, out, err = run_main(capsys, "run", str(bad), "-o", str(tmp_path / "b.h5"))
    assert rc == 2
    assert err.strip() == (f"fptmpc run: error: {bad}: [grid] cost.Ax: no such scenario "
                           f"field (did you mean cost.A_x?); valid fields are dotted paths "
                           f"like cost.A_x, controller.A, solver.method, N, T")
    assert "Traceback" not in err and not (tmp_path / "b.h5").exists()


@pytest.mark.parametrize("argv, expected", [
    (["run", "missing.toml"], "missing.toml: cannot read the study file"),
    (["run", "studies/paper.toml", "--workers", "0"], "--workers: must be >= 1, got 0"),
    (["run", "studies/paper.toml", "-o", "x.csv"], "-o: the output file should end in .h5"),
    (["status", "missing.h5"], "missing.h5: no such file"),
])
def test_bad_arguments_exit_2(argv, expected, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    rc, _, err = run_main(capsys, *argv)
    assert rc == 2 and expected in err and "Traceback" not in err


@pytest.mark.parametrize("content, expected", [
    (b'[study]\nname = "t\xff"\n', "not UTF-8 text (byte 0xff on line 2); save the study "
                                     "file as UTF-8"),
    (b'[study]\nname = "t"\n[base]\nN = 1' + b"0" * 30 + b"\n",
     "[base] N: must be in [4, 10000000]"),
    (b'[study]\nname = "t"\n[base]\nT = 1e308\n', "[base]: T: T/dt = inf controller steps"),
    (b'[study]\nname = "t"\n[base]\ndt = 1e-300\n', "([base] sets dt = 1e-300)"),
    (b'scenario = [1, 2]\n[study]\nname = "t"\n', "scenario: entry #1 is 1, not a table"),
    (b'[study]\nname = "t"\n[grid]\n"controller.A" = [-3.0, -0.3]\ncontroller.A = [-1.0]\n',
     '[grid] controller.A: given twice, as "controller.A" and as controller.A'),
    (b'[study]\nname = "t"\n[grid]\n"cost.alpha_x" = [2, 2.0]\n',
     "[grid] cost.alpha_x: values 2 and 2.0 are equal"),
    (b'[study]\nname = "t"\n[base]\nT = 0.5\n"T" = 1.0\n',
     'a key is given twice (T and "T" are the same key): keep one'),
    (b'[study]\nname = "t"\n[base]\nexact.param.g = 1.0\n',
     "[base] exact.param.g: no such plant field (did you mean exact.params.g?)"),
    (b'[study]\nname = "t"\n[base]\napproximate.u_min = 1.0\n',
     "only the exact plant (the one the controller drives) has u_min; set exact.u_min"),
    (b'[study]\nname = "t"\n[base]\nexact.u_max = -inf\n',
     "exact.u_max: -inf leaves no admissible input"),
    (b'[study]\nname = "t"\n[base.exact]\nkind = "expression"\nf = "u - k*x"\n'
     b'params = { k = 1.0 }\n[grid]\n"exact.params.kk" = [1.0, 2.0]\n',
     "[grid] exact.params.kk: exact.f uses no parameter 'kk' in any scenario"),
])
def test_bad_study_files_are_one_line_messages(content, expected, tmp_path, capsys):
    """Each of these gave a traceback or a silently wrong study before."""
    path = tmp_path / "bad.toml"
    path.write_bytes(content)
    rc, _, err = run_main(capsys, "run", str(path), "-o", str(tmp_path / "b.h5"))
    assert rc == 2 and err.startswith(f"fptmpc run: error: {path}: ")
    assert expected in err and "Traceback" not in err and len(err.splitlines()) == 1
    assert not list(tmp_path.glob("b.h5*"))


def test_usage_errors_exit_2(capsys):
    assert main(["frobnicate"]) == 2
    assert main(["status"]) == 2
    assert "usage: fptmpc" in capsys.readouterr().err


def test_other_study_in_existing_file_is_refused(tmp_path, capsys):
    a = tmp_path / "a.toml"
    a.write_text('[study]\nname = "a"\n[base]\nT = 0.3\n')
    b = tmp_path / "b.toml"
    b.write_text('[study]\nname = "b"\n[base]\nT = 0.4\n')
    out = tmp_path / "s.h5"
    sa = parse_study(a.read_text(), str(a))
    StudyStore.open(out, sa, sa.expand()).close()
    rc, _, err = run_main(capsys, "run", str(b), "-o", str(out))
    assert rc == 2
    assert f"{out}: holds a different study ('a'" in err and "--overwrite" in err
    assert read_status(out).study_name == "a"  # untouched


def test_every_subcommand_is_wired():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert {"run", "status", "scenario", "figures", "summary"} <= set(sub.choices)


# ------------------------------------------------------------ kill, status, resume, figures


def crash_study(tmp_path: Path) -> Path:
    """The paper's 8 scenarios at T = 1 s plus one diverging scenario, 50 repeats each."""
    text = (ROOT / "studies" / "paper.toml").read_text()
    text = text.replace('name = "paper"', 'name = "crash"\nrepeats = 50')
    text = text.replace("T = 10.0 ", "T = 1.0  ")
    text += '\n[[scenario]]\nname = "tiny-bound"\nbound_x = 0.05\n'
    path = tmp_path / "crash.toml"
    path.write_text(text)
    return path


@pytest.mark.slow
@pytest.mark.subprocess
def test_killed_run_keeps_finished_rows_and_resumes(tmp_path):
    study_file = crash_study(tmp_path)
    out = tmp_path / "crash.h5"
    figs = tmp_path / "figs"
    proc = subprocess.Popen(CLI + ["run", str(study_file), "-o", str(out), "--workers", "1",
                                   "--batch-size", "1"], cwd=tmp_path, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 120
        done = 0
        while time.time() < deadline and proc.poll() is None:  # a real concurrent reader
            if out.exists():
                c = read_status(out).counts
                done = c["total"] - c["pending"]
                if done >= 20:
                    break
            time.sleep(0.1)
        assert proc.poll() is None and done >= 20, proc.communicate()
        # `fptmpc status` from a third process while the run writes the file
        st = subprocess.run(CLI + ["status", str(out), "--json"], capture_output=True,
                            text=True, timeout=60)
        assert st.returncode == 0, st.stderr
        live = json.loads(st.stdout)
        assert set(live) == {"total", "ok", "diverged", "failed", "pending"}
        assert live["total"] == 450 and live["pending"] > 0 and live["ok"] + live[
            "diverged"] >= 20
        assert all(isinstance(v, int) for v in live.values())
        assert proc.poll() is None  # still running: the kill below is mid-study
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the client and its cluster processes
        proc.communicate(timeout=30)

    with open_reader(out) as f:  # the killed run's file opens and its finished rows are intact
        t = f["scenarios"]
        status = text(t["status"])
        finished = np.flatnonzero(status != "pending")
        walls = t["wall_time_s"][:]
        g0 = f["arrays/g0/x_realized"]
        for i in finished:
            row = g0[int(t["row"][i])]
            if status[i] == "ok":
                assert np.isfinite(row).all()
            assert np.isfinite(walls[i]) and t["diverged_step"][i] >= -1
    n_done = len(finished)
    assert 20 <= n_done < 450

    res = subprocess.run(CLI + ["run", str(study_file), "-o", str(out), "--workers", "1",
                                "--figures", str(figs)], cwd=tmp_path, capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert f"{n_done} already finished, {450 - n_done} to run" in res.stdout
    assert f"ran {450 - n_done} scenarios" in res.stdout  # only the unfinished ones ran
    assert f"skipped {n_done} already finished" in res.stdout

    with open_reader(out) as f:
        t = f["scenarios"]
        status = text(t["status"])
        names = text(t["name"])
        assert (status != "pending").all()
        np.testing.assert_array_equal(t["wall_time_s"][finished], walls[finished])  # kept
        assert ((status == "diverged") == np.char.startswith(names.astype(str),
                                                             "tiny-bound")).all()
        # repeats before and after the kill are bitwise identical (deterministic engine)
        x = f["arrays/g0/x_realized"]
        rows = {n: int(r) for n, r in zip(names, t["row"][:], strict=True)}
        for base in PAPER_SCENARIOS[:2]:
            first = x[rows[base]]
            for k in (1, 25, 49):
                np.testing.assert_array_equal(x[rows[f"{base}-r{k}"]], first)

    assert "wrote" in res.stdout and str(figs) in res.stdout
    pngs = sorted(figs.glob("*.png"))
    assert len(pngs) >= 24  # 3 figures per paper scenario
    for p in pngs:
        assert p.stat().st_size > 5000 and str(p) in res.stdout

    st = subprocess.run(CLI + ["status", str(out)], capture_output=True, text=True, timeout=60)
    assert st.returncode == 0
    assert "450 scenarios: ok 400, diverged 50, failed 0, pending 0" in st.stdout
    assert "tiny-bound: diverged: " in st.stdout and "bound_x = 0.05" in st.stdout


@pytest.mark.slow
def test_run_figures_on_any_study_draws_its_default_figures(tmp_path, capsys):
    """--figures on a study that is not the paper's draws what `fptmpc figures FILE -o DIR`
    draws for it (the study-level metrics figure), instead of refusing after or before."""
    study = tmp_path / "small.toml"
    study.write_text('[study]\nname = "small"\n[base]\nT = 0.2\n[grid]\n'
                     '"cost.A_x" = [1.0, 2.0]\n')
    figs = tmp_path / "figs"
    rc, out, err = run_main(capsys, "run", str(study), "-o", str(tmp_path / "small.h5"),
                            "--serial", "--figures", str(figs))
    assert rc == 0, err
    assert sorted(p.name for p in figs.iterdir()) == ["summary_metrics.pdf",
                                                      "summary_metrics.png"]
    assert "wrote 2 figure/table files" in out
    # a --serial run has no workers: its warm-up (if it shows at all) is in this process
    assert "fptmpc run: ran 2 scenarios" in out and "on the workers" not in out
    # the summary gives every parameter's unit, in the header and in the constants
    with open_study(tmp_path / "small.h5") as st:
        md = summary_markdown(st)
    header = md.split("\n| ")[1]
    assert "| cost.A_x [m] |" in header and "| rms_force [N] |" in header
    assert "`dt_h` = 0.05 s" in md and "`controller.A` = -3," in md
