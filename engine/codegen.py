"""Generated source modules on disk, so numba can cache what they compile.

numba's ``cache=True`` keys a compiled function by its source file and qualified
name, so code generated at run time (expression plants, kernels specialised to
a plant) is written to a real file in one directory per package version and
imported from there.  A module's name carries a hash of its full source: a
changed plant, template or package never reuses a stale file or cache entry.

The directory is ``$FPTMPC_CACHE_DIR`` if set, else ``~/.cache/fptmpc``; below
it, one folder per (fptmpc, numba, Python) version, and in that one numba's
cache files (``numba/``) and the expression index (``plant_index/``).

Security model (docs/cluster.md, "The code cache"): whatever is in the cache is
executed (modules) or unpickled (numba's files), so

* the cache folder must be the user's own and mode 0700 (it is created so, and
  tightened to 0700 if it is the user's and writable by nobody else); it and every
  parent up to the home folder, a sticky temp root such as ``/tmp``, or ``/``, on
  the real path (symlinks resolved), must belong to the user or root and be
  writable by nobody else (sticky folders excepted); otherwise :class:`CacheSecurityError`;
* every file in it ends with (modules, index) or carries (numba's files) an
  HMAC-SHA256 of its path in the folder and its contents under a per-user key
  (``$XDG_CONFIG_HOME/fptmpc/cache.key``, default ``~/.config/fptmpc/cache.key``,
  32 random bytes made 0600 on first use); a file whose MAC is missing or wrong
  is deleted, with a one-line notice, and regenerated; it is never executed or
  unpickled;
* modules are executed from the text this process generated or verified (never
  re-read, no ``.pyc``), and the folder is never put on ``sys.path``.
"""

from __future__ import annotations

import hashlib
import hmac
import importlib.abc
import importlib.util
import inspect
import io
import os
import pickle
import pwd
import secrets
import stat
import sys
import tempfile
from pathlib import Path
from types import ModuleType
from typing import Any

__all__ = ["CacheSecurityError", "cache_dir", "cache_key", "cache_subdir", "key_path",
           "load_module", "read_authenticated", "read_module_source", "source_hash",
           "write_authenticated"]

#: the last line of an authenticated file: this, 64 hex digits of the MAC, a newline
_MAC_TAG = b"# fptmpc-mac "
_TRAILER = len(_MAC_TAG) + 64 + 1
_KEY_BYTES = 32
_CHECKED: dict[tuple[str, int], Path] = {}
_KEYS: dict[tuple[str, int], bytes] = {}
_NOTICED: set[str] = set()


class CacheSecurityError(ValueError):
    """The code cache folder or its key is unsafe to use; the message says why and what to
    do (one line)."""


def _versions() -> str:
    import numba

    try:
        from importlib import metadata

        own = metadata.version("fptmpc")
    except Exception:  # noqa: BLE001 - a source tree that was never installed
        own = "0"
    py = f"{sys.version_info.major}{sys.version_info.minor}"
    return f"fptmpc{own}-numba{numba.__version__}-py{py}"


# ----------------------------------------------------------------------------- folders


def _user(uid: int) -> str:
    try:
        return f"{pwd.getpwuid(uid).pw_name} (uid {uid})"
    except KeyError:
        return f"uid {uid}"


def _writers(mode: int) -> str:
    who = [w for w, bit in (("group", stat.S_IWGRP), ("others", stat.S_IWOTH)) if mode & bit]
    return " and ".join(who)


def _check_own_folder(path: Path, what: str, fix: str) -> None:
    """``path`` (a real path) is a folder of this user that nobody else can write; it is
    tightened to 0700 if group/others can only read it."""
    st = os.lstat(path)
    if not stat.S_ISDIR(st.st_mode):
        raise CacheSecurityError(f"{what}: {path} is not a folder; {fix}")
    uid = os.geteuid()
    if st.st_uid != uid:
        raise CacheSecurityError(f"{what}: {path} belongs to {_user(st.st_uid)}, not to you "
                                 f"({_user(uid)}); {fix}")
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise CacheSecurityError(f"{what}: {path} is writable by {_writers(st.st_mode)} "
                                 f"(mode {stat.S_IMODE(st.st_mode):04o}); run `chmod 700 {path}` "
                                 f"if nobody else wrote to it, or {fix}")
    if st.st_mode & 0o077:
        os.chmod(path, 0o700)


def _check_parents(path: Path, what: str, fix: str) -> None:
    """Every parent of ``path`` up to the home folder, a sticky folder (``/tmp``) or ``/``
    belongs to this user or root and is writable by nobody else (sticky folders may be)."""
    home = Path(os.path.realpath(os.path.expanduser("~")))
    uid = os.geteuid()
    for parent in path.parents:
        st = os.stat(parent)
        if st.st_uid not in (uid, 0):
            raise CacheSecurityError(f"{what}: its parent folder {parent} belongs to "
                                     f"{_user(st.st_uid)}, who can replace what is in it; {fix}")
        sticky = bool(st.st_mode & stat.S_ISVTX)
        if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH) and not sticky:
            raise CacheSecurityError(f"{what}: its parent folder {parent} is writable by "
                                     f"{_writers(st.st_mode)} (mode "
                                     f"{stat.S_IMODE(st.st_mode):04o}), who can replace what "
                                     f"is in it; run `chmod go-w {parent}` or {fix}")
        if parent == home or sticky:
            return


def _safe_folder(text: str, what: str, fix: str) -> Path:
    """The real path of the folder ``text`` (``~`` expanded), created 0700 with its missing
    parents, after :func:`_check_own_folder` and :func:`_check_parents`."""
    real = Path(os.path.realpath(os.path.abspath(os.path.expanduser(text))))
    missing = []
    p = real
    while not os.path.lexists(p):
        missing.append(p)
        p = p.parent
    for q in reversed(missing):
        try:
            os.mkdir(q, 0o700)
        except FileExistsError:  # made by someone else meanwhile: the checks decide
            continue
        except OSError as exc:
            raise CacheSecurityError(f"{what}: cannot create {q} ({exc.strerror}); "
                                     f"{fix}") from None
        os.chmod(q, 0o700)
    if Path(os.path.realpath(real)) != real:
        raise CacheSecurityError(f"{what}: {real} changed (a symlink appeared) while it was "
                                 f"checked; {fix}")
    _check_parents(real, what, fix)
    _check_own_folder(real, what, fix)
    return real


def _root() -> tuple[str, str, str]:
    """(folder text, what to call it, how to fix a refusal) of the cache folder."""
    env = os.environ.get("FPTMPC_CACHE_DIR")
    if env:
        return env, "FPTMPC_CACHE_DIR", "set FPTMPC_CACHE_DIR to a folder of your own " \
            "(e.g. ~/.cache/fptmpc)"
    return os.path.join("~", ".cache", "fptmpc"), "code cache ~/.cache/fptmpc", \
        "set FPTMPC_CACHE_DIR to a folder of your own"


def cache_dir() -> Path:
    """The folder of generated modules: created 0700 on first use and checked (see the
    module docstring); never on ``sys.path``.  Raises :class:`CacheSecurityError`."""
    text, what, fix = _root()
    memo = (text, os.geteuid())
    found = _CHECKED.get(memo)
    if found is None:
        root = _safe_folder(text, what, fix)
        found = _subfolder(root, _versions().replace(".", "_"), what, fix)
        _CHECKED[memo] = found
    return found


def _subfolder(parent: Path, name: str, what: str, fix: str) -> Path:
    path = parent / name
    try:
        os.mkdir(path, 0o700)
    except FileExistsError:
        pass
    _check_own_folder(path, what, fix)
    return path


def cache_subdir(name: str) -> Path:
    """A folder ``name`` in :func:`cache_dir` (created 0700, checked the same way)."""
    _, what, fix = _root()
    return _subfolder(cache_dir(), name, what, fix)


# ----------------------------------------------------------------------------- key


def key_path() -> Path:
    """``$XDG_CONFIG_HOME/fptmpc/cache.key`` (default ``~/.config/fptmpc/cache.key``)."""
    config = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"),
                                                                ".config")
    return Path(config) / "fptmpc" / "cache.key"


def cache_key() -> bytes:
    """This user's key of the code cache's MACs (32 bytes), made on first use; raises
    :class:`CacheSecurityError` for a key file that others can read or replace."""
    path = key_path()
    memo = (str(path), os.geteuid())
    if memo in _KEYS:
        return _KEYS[memo]
    what = "code cache key"
    renew = "delete it (a new key is made and the cache rebuilt)"
    folder = _safe_folder(str(path.parent), what, "set XDG_CONFIG_HOME to a folder of your own")
    real = folder / path.name
    if not os.path.lexists(real):
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".cache.key-")
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(secrets.token_bytes(_KEY_BYTES))
                fh.flush()
                os.fsync(fh.fileno())
            os.link(tmp, real)  # never replaces a key another process made meanwhile
        except FileExistsError:
            pass
        finally:
            os.unlink(tmp)
    real = Path(os.path.realpath(real))
    st = os.stat(real)
    uid = os.geteuid()
    if not stat.S_ISREG(st.st_mode):
        raise CacheSecurityError(f"{what}: {real} is not a regular file; {renew}")
    if st.st_uid != uid:
        raise CacheSecurityError(f"{what}: {real} belongs to {_user(st.st_uid)}, not to you "
                                 f"({_user(uid)}); {renew}")
    if st.st_mode & 0o077:
        raise CacheSecurityError(f"{what}: {real} can be read or written by group/others "
                                 f"(mode {stat.S_IMODE(st.st_mode):04o}); run `chmod 600 "
                                 f"{real}` if nobody else read it, else {renew}")
    key = real.read_bytes()
    if len(key) < _KEY_BYTES:
        raise CacheSecurityError(f"{what}: {real} holds {len(key)} bytes, fewer than "
                                 f"{_KEY_BYTES}; {renew}")
    _KEYS[memo] = key
    return key


# ----------------------------------------------------------------------------- files


def _mac(path: Path, data: bytes, base: Path | None) -> bytes:
    """64 hex digits: HMAC-SHA256 of ``path`` (relative to ``base``, default
    :func:`cache_dir`) and ``data``."""
    rel = Path(path).relative_to(base or cache_dir()).as_posix()
    msg = b"fptmpc code cache v1\0" + rel.encode() + b"\0" + data
    return hmac.new(cache_key(), msg, hashlib.sha256).hexdigest().encode()


def _notice(path: Path, why: str) -> None:
    if str(path) not in _NOTICED:
        _NOTICED.add(str(path))
        print(f"fptmpc: code cache: {path} {why}; deleted, it is made again", file=sys.stderr,
              flush=True)


def write_authenticated(path: Path, data: bytes, base: Path | None = None) -> None:
    """Write ``data`` and its MAC line to ``path`` (in the cache folder ``base``, default
    :func:`cache_dir`), atomically (a temporary file, mode 0600, renamed into place)."""
    path = Path(path)
    blob = data + _MAC_TAG + _mac(path, data, base) + b"\n"
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}-")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(blob)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def read_authenticated(path: Path, base: Path | None = None) -> bytes | None:
    """The data written by :func:`write_authenticated` at ``path``; None if there is no
    such file, and if its MAC is missing or wrong (the file is then deleted, with a
    one-line notice)."""
    path = Path(path)
    try:
        blob = path.read_bytes()
    except FileNotFoundError:
        return None
    data, tail = blob[:-_TRAILER], blob[-_TRAILER:]
    ok = len(blob) >= _TRAILER and tail.startswith(_MAC_TAG) and tail.endswith(b"\n") and \
        hmac.compare_digest(tail[len(_MAC_TAG):-1], _mac(path, data, base))
    if ok:
        return data
    _notice(path, "has no valid MAC of this user's cache key (not written by fptmpc for you)")
    try:
        path.unlink()
    except FileNotFoundError:
        pass
    return None


def source_hash(*parts: str) -> str:
    """16-hex sha256 of the concatenated ``parts`` (a module-name suffix)."""
    h = hashlib.sha256()
    for p in parts:
        h.update(p.encode())
        h.update(b"\0")
    return h.hexdigest()[:16]


def read_module_source(name: str) -> str | None:
    """The authenticated text of the cached module ``name`` (None if absent or refused)."""
    data = read_authenticated(cache_dir() / f"{name}.py")
    return None if data is None else data.decode()


class _TextLoader(importlib.abc.Loader):
    """Executes a module from text already in memory (no re-read of the file, no .pyc)."""

    def __init__(self, text: str) -> None:
        self._text = text

    def create_module(self, spec: Any) -> None:
        return None

    def exec_module(self, module: ModuleType) -> None:
        code = compile(self._text, module.__file__, "exec", dont_inherit=True)
        exec(code, module.__dict__)  # noqa: S102 - our own generated, authenticated text


def load_module(name: str, source: str) -> ModuleType:
    """Import the generated module ``name`` with text ``source`` from :func:`cache_dir`.

    The file (``source`` and its MAC line) is written once, atomically, and reused while
    it holds the same text with a valid MAC; the module is executed from ``source``
    itself and its ``cache=True`` functions keep numba's files, authenticated, in the
    folder's ``numba/``.  ``name`` should carry :func:`source_hash` of ``source``.
    """
    if name in sys.modules:
        return sys.modules[name]
    path = cache_dir() / f"{name}.py"
    data = source.encode()
    if read_authenticated(path) != data:
        write_authenticated(path, data)
    spec = importlib.util.spec_from_file_location(name, path, loader=_TextLoader(source))
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
        _authenticate_numba(module)
    except BaseException:
        sys.modules.pop(name, None)
        raise
    return module


# ----------------------------------------------------------------------------- numba


_NUMBA: list[type] = []


def _numba_cache_class() -> type:
    """A numba FunctionCache whose files live in ``cache_dir()/numba`` (whatever
    NUMBA_CACHE_DIR says) and carry MACs: numba unpickles only files written for this
    user's key."""
    if _NUMBA:
        return _NUMBA[0]
    from numba.core import caching

    class Locator(caching._SourceFileBackedLocatorMixin, caching._CacheLocator):
        def __init__(self, py_func: Any, py_file: str) -> None:
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            self.folder = cache_subdir("numba")  # of the cache the module was loaded from

        def ensure_cache_path(self) -> None:
            os.makedirs(self.folder, mode=0o700, exist_ok=True)

        def get_cache_path(self) -> str:
            return str(self.folder)

        @classmethod
        def from_function(cls, py_func: Any, py_file: str) -> Locator:
            return cls(py_func, py_file)

    class Impl(caching.CompileResultCacheImpl):
        def __init__(self, py_func: Any) -> None:  # one locator, whatever numba's config
            self._lineno = py_func.__code__.co_firstlineno
            file = inspect.getfile(py_func)
            self._locator = Locator(py_func, file)
            fullname = f"{os.path.splitext(os.path.basename(file))[0]}.{py_func.__qualname__}"
            self._filename_base = self.get_filename_base(fullname, getattr(sys, "abiflags", ""))

    class File(caching.IndexDataCacheFile):
        base: Path

        def _load_index(self) -> dict:
            blob = read_authenticated(Path(self._index_path), self.base)
            if blob is None:
                return {}
            f = io.BytesIO(blob)
            if pickle.load(f) != self._version:
                return {}
            stamp, overloads = pickle.loads(f.read())
            return overloads if stamp == self._source_stamp else {}

        def _save_index(self, overloads: dict) -> None:
            data = self._dump((self._source_stamp, overloads))
            write_authenticated(Path(self._index_path),
                                pickle.dumps(self._version, protocol=-1) + data, self.base)

        def _load_data(self, name: str) -> Any:
            blob = read_authenticated(Path(self._data_path(name)), self.base)
            if blob is None:
                raise FileNotFoundError(name)  # numba: no entry, compile
            return pickle.loads(blob)

        def _save_data(self, name: str, data: Any) -> None:
            write_authenticated(Path(self._data_path(name)), self._dump(data), self.base)

    class AuthenticatedCache(caching.FunctionCache):
        _impl_class = Impl

        def __init__(self, py_func: Any) -> None:
            super().__init__(py_func)
            self._cache_file = File(self._cache_path, self._impl.filename_base,
                                    self._impl.locator.get_source_stamp())
            self._cache_file.base = self._impl.locator.folder.parent

    _NUMBA.append(AuthenticatedCache)
    return AuthenticatedCache


def _authenticate_numba(module: ModuleType) -> None:
    """Give every ``cache=True`` function of ``module`` (a module global) the authenticated
    cache before anything calls it (numba reads its cache on the first call)."""
    from numba.core.caching import FunctionCache
    from numba.core.dispatcher import Dispatcher

    cls = _numba_cache_class()
    for obj in list(vars(module).values()):
        if isinstance(obj, Dispatcher) and type(obj._cache) is FunctionCache and \
                obj.py_func.__module__ == module.__name__:
            obj._cache = cls(obj.py_func)
