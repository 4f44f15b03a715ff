"""vsc-robot: output-feedback sliding-mode tracking of robot arms (Oh & Khalil, 1994) on MuJoCo.

The entry points for your own controller (see :mod:`vsc_robot.testbed`) are importable from here:
``load_scenario``, ``desired_path``, ``nominal_model``, ``run_controller``, ``write_controller_run``,
``load_controller``; they load lazily, so
``import vsc_robot`` stays cheap.

Compiled kernels are cached by numba in a directory named after a digest of this package's
sources (``~/.cache/vsc-robot/numba-<digest>``, or under ``$NUMBA_CACHE_DIR`` when set). Numba
invalidates a cached kernel only when its own file changes, not when a function it inlines from
another file does (the loop inlines the sensor, estimator and law kernels); keying the directory on
every source file makes an edit anywhere start from a fresh cache instead of running stale code.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

__version__ = "0.2.0"

_PUBLIC = {"load_scenario", "desired_path", "nominal_model", "run_controller", "write_controller_run",
           "load_controller"}
__all__ = sorted(_PUBLIC)


def source_digest(pkg: Path) -> str:
    """A digest of every ``.py`` file under ``pkg`` (names and contents), 16 hex digits."""
    digest = hashlib.sha256()
    for f in sorted(pkg.rglob("*.py")):
        digest.update(str(f.relative_to(pkg)).encode())
        digest.update(f.read_bytes())
    return digest.hexdigest()[:16]


def _numba_cache_dir() -> None:
    """Points numba's cache at a directory keyed on the package's sources (see the module docstring)."""
    leaf = f"numba-{source_digest(Path(__file__).resolve().parent)}"
    user = os.environ.get("NUMBA_CACHE_DIR", "")
    if Path(user).name == leaf:
        return  # set by this package in a parent process (sweep workers, subprocesses)
    if user:
        target = Path(user) / leaf
    else:
        target = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "vsc-robot" / leaf
    try:
        target.mkdir(parents=True, exist_ok=True)
    except OSError:
        return  # not writable: numba's default (beside the sources), with its caveat
    os.environ["NUMBA_CACHE_DIR"] = str(target)
    import sys

    if "numba" in sys.modules:  # numba read its config already: make it read the new directory
        from numba.core import config

        config.reload_config()


_numba_cache_dir()


# --------------------------------------------------------------------------- a damaged or full kernel cache
_said: set[str] = set()


def _say_once(key: str, text: str) -> None:
    if key not in _said:
        _said.add(key)
        import sys

        print(f"vsc-robot: {text}", file=sys.stderr, flush=True)


def _guard_numba_cache(caching) -> None:
    """Makes numba's on-disk cache fail soft: a damaged (truncated) index or kernel file is removed and the
    kernel compiled again, with one line saying so (numba would raise ``UnpicklingError`` on every run until
    the file is deleted by hand); a cache that cannot be written (a full ``~/.cache``) is one line naming
    the directory, and the run goes on with the kernels compiled in memory."""
    cls = caching.IndexDataCacheFile
    if getattr(cls, "_vsc_guarded", False):
        return
    load_index, load_data = cls._load_index, cls._load_data

    def discard(path: str, exc: BaseException) -> None:
        try:
            os.unlink(path)
        except OSError:
            pass
        _say_once(path, f"the compiled-kernel cache file {path} was damaged ({type(exc).__name__}); discarded it, "
                        "compiling that kernel again (once)")

    def _load_index(self):
        try:
            return load_index(self)
        except OSError:
            return {}
        except Exception as exc:  # noqa: BLE001 - UnpicklingError, EOFError, ...: a damaged file
            discard(self._index_path, exc)
            return {}

    def _load_data(self, name):
        try:
            return load_data(self, name)
        except OSError:
            raise  # numba's load() treats a missing file as a miss
        except Exception as exc:  # noqa: BLE001
            discard(self._data_path(name), exc)
            return None

    cls._load_index, cls._load_data, cls._vsc_guarded = _load_index, _load_data, True
    save_overload = caching.Cache.save_overload

    def _save_overload(self, sig, data):
        try:
            return save_overload(self, sig, data)
        except OSError as exc:
            where = getattr(self, "_cache_path", None) or os.environ.get("NUMBA_CACHE_DIR", "the numba cache")
            _say_once("save", f"warning: cannot save compiled kernels to {where}: {exc.strerror or exc}; going on "
                              "without the cache (the next run compiles them again)")

    caching.Cache.save_overload = _save_overload


def _install_cache_guard() -> None:
    import sys

    if "numba.core.caching" in sys.modules:
        _guard_numba_cache(sys.modules["numba.core.caching"])
        return
    import importlib.abc

    class _GuardOnImport(importlib.abc.MetaPathFinder):
        """Patches numba.core.caching right after it is imported (``import vsc_robot`` stays free of numba)."""

        def find_spec(self, name, path, target=None):
            if name != "numba.core.caching":
                return None
            for finder in sys.meta_path:
                if finder is self or not hasattr(finder, "find_spec"):
                    continue
                spec = finder.find_spec(name, path, target)
                if spec is not None and spec.loader is not None and hasattr(spec.loader, "exec_module"):
                    original = spec.loader.exec_module

                    def exec_module(module, _original=original):
                        _original(module)
                        _guard_numba_cache(module)

                    spec.loader.exec_module = exec_module
                    with __import__("contextlib").suppress(ValueError):
                        sys.meta_path.remove(self)
                    return spec
            return None

    sys.meta_path.insert(0, _GuardOnImport())


_install_cache_guard()


def __getattr__(name: str):
    if name in _PUBLIC:
        from vsc_robot import testbed

        return getattr(testbed, name)
    raise AttributeError(f"module 'vsc_robot' has no attribute {name!r}")
