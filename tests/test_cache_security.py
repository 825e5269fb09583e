"""The code cache executes only what this user's fptmpc wrote (issue 24): a folder others
can write or own is refused, a module or numba cache file without a valid MAC of the
user's key is never executed or unpickled, and a key file others can read is refused."""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from fptmpc.engine import codegen, expression_codegen, kernels
from fptmpc.engine.expression_tree import parse_expression

NOBODY = 65534


@pytest.fixture
def private(tmp_path, monkeypatch):
    """A cache folder and key of this test's own (FPTMPC_CACHE_DIR, XDG_CONFIG_HOME)."""
    monkeypatch.setenv("FPTMPC_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    monkeypatch.setattr(kernels, "_MEMO", {})
    yield tmp_path
    for name, mod in list(sys.modules.items()):  # later tests get modules of their own cache
        if str(getattr(mod, "__file__", None) or "").startswith(str(tmp_path)):
            del sys.modules[name]


def _refused(match: str) -> str:
    with pytest.raises(ValueError, match=match) as err:
        codegen.cache_dir()
    text = str(err.value)
    assert "\n" not in text and "FPTMPC_CACHE_DIR" in text
    return text


def _give_away(path: Path) -> str:
    """chown ``path`` to nobody; where that is impossible, make it writable by others: a
    refusal either way (the message says which)."""
    try:
        os.chown(path, NOBODY, NOBODY)
        return "belongs to"
    except PermissionError:
        os.chmod(path, 0o777)
        return "writable by"


def test_a_folder_writable_by_group_or_others_is_refused(private, monkeypatch):
    for mode, who in ((0o777, "group and others"), (0o770, "group"), (0o703, "others")):
        folder = private / f"open{mode:o}"
        folder.mkdir()
        os.chmod(folder, mode)
        monkeypatch.setenv("FPTMPC_CACHE_DIR", str(folder))
        assert f"chmod 700 {folder}" in _refused(f"writable by {who}")
    # a parent writable by others (not sticky) is refused too: it can rename the cache away
    parent = private / "shared"
    parent.mkdir()
    os.chmod(parent, 0o777)
    monkeypatch.setenv("FPTMPC_CACHE_DIR", str(parent / "mine"))
    assert "chmod go-w" in _refused(f"parent folder {parent} is writable")
    # a symlink to an open folder: the real path is checked
    link = private / "link"
    link.symlink_to(private / "open777")
    monkeypatch.setenv("FPTMPC_CACHE_DIR", str(link))
    _refused(f"{private / 'open777'} is writable")


def test_a_sticky_temp_root_is_a_fine_parent_and_new_folders_are_private(private, monkeypatch):
    tmp_root = private / "tmp"
    tmp_root.mkdir()
    os.chmod(tmp_root, 0o1777)
    monkeypatch.setenv("FPTMPC_CACHE_DIR", str(tmp_root / "me" / "fptmpc-cache"))
    folder = codegen.cache_dir()
    for p in (tmp_root / "me", tmp_root / "me" / "fptmpc-cache", folder):
        assert os.stat(p).st_mode & 0o777 == 0o700
    # an existing cache folder of one's own that others may only read is tightened to 0700
    mine = private / "readable"
    mine.mkdir()
    os.chmod(mine, 0o755)
    monkeypatch.setenv("FPTMPC_CACHE_DIR", str(mine))
    codegen.cache_dir()
    assert os.stat(mine).st_mode & 0o777 == 0o700


def test_a_folder_owned_by_another_user_is_refused(private, monkeypatch):
    theirs = private / "theirs"
    theirs.mkdir(mode=0o700)
    how = _give_away(theirs)
    monkeypatch.setenv("FPTMPC_CACHE_DIR", str(theirs))
    _refused(f"{theirs} {how}")
    # the classic plant: another user made /tmp/$USER first; the cache below it is refused
    parent = private / "their_parent"
    parent.mkdir(mode=0o755)
    (parent / "fptmpc-cache").mkdir(mode=0o700)
    how = _give_away(parent)
    monkeypatch.setenv("FPTMPC_CACHE_DIR", str(parent / "fptmpc-cache"))
    _refused(f"parent folder {parent} (belongs to|is writable)" if how == "belongs to"
             else f"parent folder {parent} is writable")


def test_the_cache_folder_is_never_on_sys_path(private):
    src = "VALUE = 7\n"
    mod = codegen.load_module("fptmpc_test_" + codegen.source_hash(src), src)
    assert mod.VALUE == 7 and mod.__file__.startswith(str(codegen.cache_dir()))
    assert not any(p and Path(p).resolve() == codegen.cache_dir() for p in sys.path)


_PLANT = textwrap.dedent("""
    import pathlib
    pathlib.Path({marker!r}).write_text("planted code ran")
    from numba import njit

    @njit
    def derivs(x, v, u, th):
        return (u, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
""")


def test_a_planted_module_without_a_valid_mac_is_never_executed_and_is_replaced(private, capsys):
    expr = parse_expression("u - k*x - 0.25*v + 0.125*sin(x)")
    names = ("k",)
    marker = private / "planted-code-ran"
    planted = _PLANT.format(marker=str(marker))
    name = "fptmpc_plant_" + codegen.source_hash(planted)   # name and hash agree
    folder = codegen.cache_dir()
    index = expression_codegen._index_path(expr, names)
    # 1. the index and module today's code wrote (no MAC), pointing at the plant
    (folder / f"{name}.py").write_text(planted)
    index.write_text(name)
    module = expression_codegen.module_for(expr, names)
    assert not marker.exists()
    assert module.__name__ != name and module.__name__.startswith("fptmpc_plant_")
    assert codegen.read_authenticated(index) == module.__name__.encode()  # replaced
    assert "no valid MAC" in capsys.readouterr().err
    # 2. an authenticated index (say, copied) naming an unauthenticated module
    codegen.write_authenticated(index, name.encode())
    again = expression_codegen.module_for(expr, names)
    assert not marker.exists()
    assert again is module and not (folder / f"{name}.py").exists()   # deleted
    assert codegen.read_authenticated(index) == module.__name__.encode()
    err = capsys.readouterr().err
    assert f"{name}.py has no valid MAC" in err and len(err.strip().splitlines()) == 1


_NUMBA_PROBE = textwrap.dedent("""
    import json
    from fptmpc.engine import codegen
    src = "from numba import njit\\n\\n\\n@njit(cache=True)\\ndef f(x):\\n    return x + 1.5\\n"
    m = codegen.load_module("fptmpc_test_" + codegen.source_hash(src), src)
    y = m.f(1.0)
    print(json.dumps({"y": y, "hits": sum(m.f.stats.cache_hits.values()),
                      "misses": sum(m.f.stats.cache_misses.values())}))
""")


class _Evil:
    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('unpickled')",))


@pytest.mark.slow
def test_a_tampered_numba_cache_file_is_not_loaded(private):
    env = dict(os.environ)

    def probe() -> dict:
        out = subprocess.run([sys.executable, "-c", _NUMBA_PROBE], env=env, text=True,
                             capture_output=True, timeout=600)
        assert out.returncode == 0, out.stderr
        return json.loads(out.stdout.strip().splitlines()[-1])

    assert probe()["misses"] == 1
    assert probe() == {"y": 2.5, "hits": 1, "misses": 0}   # numba's disk cache works
    root = Path(os.environ["FPTMPC_CACHE_DIR"])
    marker = private / "pickle-ran"
    evil = pickle.dumps(_Evil(str(marker)))
    # a data file replaced by a pickle that runs code, with a made-up MAC line
    data = sorted(root.rglob("fptmpc_test_*.nbc"))
    assert data
    for p in data:
        p.write_bytes(evil + b"# fptmpc-mac " + b"0" * 64 + b"\n")
    assert probe() == {"y": 2.5, "hits": 0, "misses": 1}
    assert not marker.exists()
    assert probe()["hits"] == 1   # written again, authenticated
    # an index replaced by numba's version header and a pickle that runs code, no MAC
    import numba

    for p in sorted(root.rglob("fptmpc_test_*.nbi")):
        p.write_bytes(pickle.dumps(numba.__version__, protocol=-1) + evil)
    assert probe() == {"y": 2.5, "hits": 0, "misses": 1}
    assert not marker.exists()


def test_generated_kernels_keep_numba_files_authenticated(private):
    from numba.core.dispatcher import Dispatcher

    from fptmpc.engine.models import Duffing

    module = kernels.plan_kernels(Duffing().derivs)
    cached = [o for o in vars(module).values() if isinstance(o, Dispatcher)
              and o.py_func.__module__ == module.__name__]
    assert cached and all(type(o._cache).__name__ == "AuthenticatedCache" for o in cached)
    assert all(Path(o._cache.cache_path).parent == Path(module.__file__).parent
               for o in cached)


def _key_file(private: Path, mode: int) -> Path:
    folder = private / "config" / "fptmpc"
    folder.mkdir(parents=True, mode=0o700)
    key = folder / "cache.key"
    key.write_bytes(os.urandom(32))
    os.chmod(key, mode)
    return key


def test_a_key_file_others_can_read_is_refused(private):
    key = _key_file(private, 0o644)
    src = "VALUE = 8\n"
    with pytest.raises(ValueError, match=r"cache\.key can be read") as err:
        codegen.load_module("fptmpc_test_" + codegen.source_hash(src), src)
    assert f"chmod 600 {key}" in str(err.value) and "\n" not in str(err.value)
    os.chmod(key, 0o600)
    how = _give_away(key)
    if how == "belongs to":
        os.chmod(key, 0o600)
    with pytest.raises(ValueError, match="cache.key (belongs to|can be read)"):
        codegen.load_module("fptmpc_test_" + codegen.source_hash(src), src)


def test_the_key_is_made_private_on_first_use(private):
    src = "VALUE = 9\n"
    codegen.load_module("fptmpc_test_" + codegen.source_hash(src), src)
    key = private / "config" / "fptmpc" / "cache.key"
    assert os.stat(key).st_mode & 0o777 == 0o600 and len(key.read_bytes()) == 32
    assert os.stat(key.parent).st_mode & 0o777 == 0o700


def test_a_worker_says_why_its_cache_is_refused(private, monkeypatch, capsys):
    import threading

    from fptmpc.studies.worker_init import dask_setup

    folder = private / "open"
    folder.mkdir(mode=0o777)
    os.chmod(folder, 0o777)
    monkeypatch.setenv("FPTMPC_CACHE_DIR", str(folder))
    t = threading.Thread(target=dask_setup, args=(None,))  # not the main thread: no signals
    t.start()
    t.join()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("fptmpc worker: FPTMPC_CACHE_DIR:")
    assert f"chmod 700 {folder}" in err[0]
