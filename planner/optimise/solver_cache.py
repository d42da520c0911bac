"""Compiled solvers, built once per machine and kept in the user's cache folder.

Creating a CasADi ``nlpsol`` for the formation NLP (deriving its Jacobian and Hessian) costs
seconds in every process, although it depends only on the problem's *structure*. A
:class:`SolverCache` turns the solver's functions into C code once, compiles them with the
system C compiler into a shared library and keeps it under a key of everything the code depends
on; later processes load the library (a few milliseconds) instead of deriving the graph again.

Where it lives: ``$QFP_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/quadruped-formation-planner``,
else ``~/.cache/quadruped-formation-planner`` (``plan-from-map --cache-dir DIR`` sets the
first). ``QFP_SOLVER_CACHE=off`` switches compiling off (solvers are then built in memory, as
without a compiler).

An entry is a manifest ``nlp/<key>.json`` (the key's fields, the library's file name and its
SHA-256) and the library ``nlp/<key>-<sha>.so`` it names. The key is the SHA-256 of the
caller's structure description together with the CasADi version, the compiler (path, size and
date of the program) and its flags. A library is only loaded when its hash matches the manifest
and the manifest's fields match the key; anything else (a truncated file, a stale or foreign
entry) is rebuilt, never trusted. Builders write into a private temporary folder and move the
finished library and then the manifest into place with atomic renames; libraries are named by
their content, so a process never sees a file being replaced under it. A lock file serialises
builders of the same key (the second waits and then finds the entry built).

Small results that, like the solvers, depend only on the team and the code (the narrowest
passable width of :mod:`planner.optimise.limits`, a local solve per team and offset that every
run with a passage needs) are kept beside them as ``values/<key>.json`` (:meth:`SolverCache.value`):
the key's fields and the value; a file that does not parse or whose fields differ is computed
again and replaced (written to a temporary file and renamed).

A miss is compiled in the background by default (``build = "background"``): the calling process
writes the C code (about a second), starts a detached compiler process that holds the key's lock
and installs the library as above, and builds its own solver in memory for this run (a few
seconds) instead of waiting 10-150 s for the compiler; the next process that needs the
structure loads the library. A process that finds a background build of its key under way also
builds in memory; one warning line says which of the two happened. ``build = "wait"``
(``QFP_SOLVER_BUILD=wait``) compiles before returning, for benchmarks that time compiled solves
from the first plan; it also waits for a background build of the same key to finish.

Without a C compiler (``CC`` unset and no ``cc``/``gcc`` on the path, or ``CC`` naming a program
that does not exist), with an unwritable cache folder or a failed compile, :meth:`library`
returns ``None`` and the caller builds its solver in memory; one warning line says so (a compile
that fails in the background leaves no entry, so a later run tries again).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from planner.errors import ConfigError, SolverCacheWarning

__all__ = ["SolverCache", "SolverCacheWarning", "cache_folder", "default_cache_dir", "ENV_DIR",
           "ENV_SWITCH", "ENV_BUILD", "BUILD_MODES"]

#: Environment variable that names the cache folder.
ENV_DIR = "QFP_CACHE_DIR"
#: Environment variable that switches compiled solvers off (``off``, ``0``, ``no``).
ENV_SWITCH = "QFP_SOLVER_CACHE"
#: Environment variable that says how a miss is compiled (:data:`BUILD_MODES`).
ENV_BUILD = "QFP_SOLVER_BUILD"
#: ``background``: compile in a detached process and build in memory meanwhile; ``wait``:
#: compile before returning.
BUILD_MODES = ("background", "wait")
#: Folder name under the XDG cache home.
_APP = "quadruped-formation-planner"
#: Flags the library is compiled with. -O1 costs a longer compile once per problem structure
#: (paper-mixed-v0: 6.7 s at -O0, 19.5 s at -O1) and makes every warm solve faster (IPOPT's
#: Hessian and Jacobian calls: paper-mixed 1.05 -> 0.74 s, narrow-gap 2.2 -> 1.6 s per plan;
#: benchmarks/README.md, "Compiler flags").
DEFAULT_FLAGS = ("-O1",)
#: Longest a compile may take, s.
_COMPILE_TIMEOUT_S = 900.0


def default_cache_dir(environ: Mapping[str, str] | None = None) -> Path:
    """The cache folder by the environment (see the module docstring)."""
    env = os.environ if environ is None else environ
    if env.get(ENV_DIR):
        return Path(env[ENV_DIR]).expanduser()
    base = env.get("XDG_CACHE_HOME") or str(Path("~/.cache").expanduser())
    return Path(base) / _APP


def _warn(message: str, depth: int = 0) -> None:
    """One warning line (the CLI shows each distinct message once), attributed to the caller
    of the public method ``depth`` frames above the one that warns."""
    warnings.warn(message, SolverCacheWarning, stacklevel=3 + depth)


@dataclass(frozen=True)
class SolverCache:
    """Compiled solver libraries under ``root``.

    Attributes
    ----------
    root
        The cache folder (created on first build).
    compiler
        The C compiler command (``shlex``-split); ``None`` means ``$CC``, else ``cc`` or
        ``gcc`` from the path. A name that is not an existing program means "no compiler".
    flags
        Compiler flags (besides ``-shared -fPIC``); part of the key.
    enabled
        False: :meth:`library` always returns ``None`` without a warning.
    build
        How a miss is compiled, one of :data:`BUILD_MODES` (see the module docstring).
    background_builds
        Most compiles under way in the background in this folder at once (``None``: half
        the machine's cores, at least one). A miss beyond it builds in memory and leaves the
        compile to a later run: a campaign on an empty cache would otherwise start one gcc
        (up to a gigabyte of memory each) per new structure within seconds.
    """

    root: Path
    compiler: str | None = None
    flags: tuple[str, ...] = DEFAULT_FLAGS
    enabled: bool = True
    build: str = "background"
    background_builds: int | None = None
    _env: Mapping[str, str] = field(default_factory=lambda: dict(os.environ), repr=False,
                                    compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root).expanduser())
        if isinstance(self.flags, str) or not all(isinstance(f, str) for f in self.flags):
            raise ConfigError(f"expected a tuple of strings, got {self.flags!r}",
                              field="solver_cache.flags")
        object.__setattr__(self, "flags", tuple(self.flags))
        if self.build not in BUILD_MODES:
            raise ConfigError(f"expected one of {', '.join(BUILD_MODES)}, got {self.build!r}",
                              field="solver_cache.build")
        if self.background_builds is not None and (
                isinstance(self.background_builds, bool)
                or not isinstance(self.background_builds, int) or self.background_builds < 1):
            raise ConfigError(f"expected a whole number >= 1 or None, got "
                              f"{self.background_builds!r}", field="solver_cache.background_builds")

    @classmethod
    def from_environment(cls, environ: Mapping[str, str] | None = None) -> SolverCache:
        """The cache the environment asks for (folder, ``CC``, on/off)."""
        env = dict(os.environ if environ is None else environ)
        on = env.get(ENV_SWITCH, "on").strip().lower() not in ("off", "0", "no", "false")
        build = env.get(ENV_BUILD, "").strip().lower() or "background"
        if build not in BUILD_MODES:
            raise ConfigError(f"expected one of {', '.join(BUILD_MODES)}, got "
                              f"{env[ENV_BUILD]!r}", field=ENV_BUILD)
        return cls(root=default_cache_dir(env), enabled=on, build=build, _env=env)

    # -- the compiler ----------------------------------------------------------------------------
    def compiler_command(self) -> list[str] | None:
        """The compiler as an argument list with its program resolved, or None if missing."""
        text = self.compiler if self.compiler is not None else self._env.get("CC")
        candidates = [shlex.split(text)] if text else [["cc"], ["gcc"]]
        for cmd in candidates:
            if not cmd:
                continue
            prog = shutil.which(cmd[0], path=self._env.get("PATH"))
            if prog is not None:
                return [prog, *cmd[1:]]
        return None

    def key_digest(self, key: Mapping[str, Any], command: list[str]) -> tuple[str, dict]:
        """SHA-256 (hex) of the full key and the full key itself."""
        import casadi

        st = os.stat(command[0])
        full = {"key": dict(key), "casadi": casadi.__version__,
                "compiler": [os.path.realpath(command[0]), *command[1:]],
                "compiler_stat": [st.st_size, st.st_mtime_ns], "flags": list(self.flags),
                "platform": sys.platform}
        return _keyed(full)

    # -- lookup and build ------------------------------------------------------------------------
    def library(self, key: Mapping[str, Any],
                generate: Callable[[Path, str], Path]) -> Path | None:
        """The compiled library for ``key``, built with ``generate`` on a miss.

        Parameters
        ----------
        key
            JSON-serialisable description of everything the generated code depends on.
        generate
            ``generate(directory, name)`` writes the C code into ``directory`` and returns the
            path of the ``.c`` file; ``name`` is a valid C identifier.

        Returns
        -------
        The path of the library to load, or ``None`` (no compiler, cache switched off or
        unwritable, the compile failed, or it runs in the background: the caller builds in
        memory).
        """
        if not self.enabled:
            return None
        command = self.compiler_command()
        if command is None:
            cc = self.compiler if self.compiler is not None else self._env.get("CC", "cc/gcc")
            _warn(f"no C compiler ('{cc}' not found): building solvers in memory, which "
                  "is slower to start; install gcc or set CC to use compiled solvers")
            return None
        digest, full = self.key_digest(key, command)
        hit = self._lookup(digest, full)
        if hit is not None:
            return hit
        try:
            if self.build == "wait":
                return self._build(digest, full, command, generate)
            return self._build_in_background(digest, full, command, generate)
        except (OSError, subprocess.SubprocessError, RuntimeError) as exc:
            # an unwritable folder, a failed compile or code generation (CasADi raises
            # RuntimeError): the solver still works, built in memory
            _warn(f"compiling the solver failed ({' '.join(str(exc).split())[:200]}): "
                  "building it in memory")
            return None

    def _folder(self) -> Path:
        return self.root / "nlp"

    def _lookup(self, digest: str, full: Mapping[str, Any]) -> Path | None:
        manifest = self._folder() / f"{digest}.json"
        try:
            entry = json.loads(manifest.read_text())
            lib = self._folder() / str(entry["library"])
            ok = entry.get("key") == full and _sha256(lib) == entry.get("sha256")
        except (OSError, ValueError, KeyError, TypeError):
            return None
        return lib if ok else None

    def _build(self, digest: str, full: Mapping[str, Any], command: list[str],
               generate: Callable[[Path, str], Path]) -> Path:
        folder = self._folder()
        folder.mkdir(parents=True, exist_ok=True)
        with _Lock(folder / f"{digest}.lock"):
            hit = self._lookup(digest, full)  # built by another process while we waited
            if hit is not None:
                return hit
            self._sweep()
            with tempfile.TemporaryDirectory(dir=folder, prefix=".build-") as tmp:
                t0 = time.perf_counter()
                name = f"qfp_{digest[:16]}"
                source = generate(Path(tmp), name)
                t1 = time.perf_counter()
                out = Path(tmp) / f"{name}.so"
                subprocess.run(self._compile_args(command, source, out), check=True,
                               capture_output=True, timeout=_COMPILE_TIMEOUT_S)
                t2 = time.perf_counter()
                return _install(folder, digest, full, out, source, generate_s=t1 - t0,
                                compile_s=t2 - t1)

    def _sweep(self) -> None:
        """Remove build folders older than any compile may take: left by a builder that was
        killed (a container stopped mid-compile), they would stay for good."""
        now = time.time()
        for old in self._folder().glob(".build-*"):
            with contextlib.suppress(OSError):
                if now - old.stat().st_mtime > 2.0 * _COMPILE_TIMEOUT_S:
                    shutil.rmtree(old, ignore_errors=True)

    def _compile_args(self, command: list[str], source: Path, out: Path) -> list[str]:
        return [*command, *self.flags, "-fPIC", "-shared", str(source), "-o", str(out), "-lm"]

    def _build_in_background(self, digest: str, full: Mapping[str, Any], command: list[str],
                             generate: Callable[[Path, str], Path]) -> Path | None:
        """Write the code and leave its compile and install to a detached process that
        holds the key's lock (an entry another process finished meanwhile is returned)."""
        folder = self._folder()
        folder.mkdir(parents=True, exist_ok=True)
        self._sweep()
        lock = _Lock(folder / f"{digest}.lock")
        if not lock.acquire(block=False):
            _warn("another process is compiling the solver for this problem structure: "
                  "this run builds it in memory, later runs load it compiled", depth=1)
            return None
        try:
            hit = self._lookup(digest, full)
            if hit is not None:
                return hit
            limit = self.background_builds or max(1, (os.cpu_count() or 2) // 2)
            others = self.builds_in_progress() - 1  # the lock just taken counts too
            if others >= limit:
                _warn(f"{others} solver compile{'s are' if others > 1 else ' is'} already "
                      "under way: this run builds its solver in memory, a later run compiles "
                      "it", depth=1)
                return None
            tmp = Path(tempfile.mkdtemp(dir=folder, prefix=".build-"))
            try:
                t0 = time.perf_counter()
                name = f"qfp_{digest[:16]}"
                source = generate(tmp, name)
                out = tmp / f"{name}.so"
                job = {"folder": str(folder), "digest": digest, "key": full,
                       "args": self._compile_args(command, source, out), "out": str(out),
                       "source": str(source), "generate_s": time.perf_counter() - t0}
                (tmp / "job.json").write_text(json.dumps(job))
                # The builder inherits the lock's open file, so the lock is held until it
                # exits. A shell starts it in the background and returns at once: the builder
                # is nobody's child here and outlives this process.
                # It imports this package from where this process did (a source checkout
                # run without installing it included).
                root = str(Path(__file__).resolve().parents[2])
                env = dict(os.environ, PYTHONPATH=os.pathsep.join(
                    [root, *filter(None, [os.environ.get("PYTHONPATH")])]))
                subprocess.run(
                    ["/bin/sh", "-c", '"$@" &', "sh", sys.executable, "-m",
                     "planner.optimise.solver_cache", str(tmp / "job.json")],
                    stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL, pass_fds=lock.fds(), start_new_session=True,
                    cwd=folder, env=env, check=True, timeout=60)
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise
        finally:
            lock.close()  # closing only our descriptor: the child's keeps the lock
        _warn("compiling the solver for this problem structure in the background (cached for "
              "later runs): this run builds it in memory", depth=1)
        return None

    def wait_for_builds(self) -> None:
        """Block until every build of this folder under way has finished (any process's that
        holds a key's lock, the background builders among them)."""
        for path in sorted(self._folder().glob("*.lock")):
            with _Lock(path):
                pass

    def builds_in_progress(self) -> int:
        """How many keys of this folder a builder holds the lock of."""
        n = 0
        for path in self._folder().glob("*.lock"):
            lock = _Lock(path)
            if lock.acquire(block=False):
                lock.release()
            else:
                n += 1
        return n

    def value(self, key: Mapping[str, Any], compute: Callable[[], Any], *,
              encode: Callable[[Any], Any], decode: Callable[[Any], Any]) -> Any:
        """A small computed value kept under ``key``: read from the cache, else ``compute()``d
        and stored.

        Parameters
        ----------
        key
            JSON-serialisable description of everything the value depends on (with the
            CasADi version added).
        compute
            Computes the value on a miss.
        encode, decode
            Turn the value into JSON data and back; a ``decode`` that raises ``ValueError``,
            ``KeyError`` or ``TypeError`` (a damaged file) counts as a miss.
        """
        if not self.enabled:
            return compute()
        import casadi

        digest, full = _keyed({"key": dict(key), "casadi": casadi.__version__})
        path = self.root / "values" / f"{digest}.json"
        try:
            entry = json.loads(path.read_text())
            if entry.get("key") == full:
                return decode(entry["value"])
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            pass
        value = compute()
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".value-", suffix=".json")
            with os.fdopen(fd, "w") as fh:
                json.dump({"key": full, "value": encode(value)}, fh)
            os.replace(tmp, path)
        except OSError:
            pass  # an unwritable cache only costs the computation next time
        return value

    # -- housekeeping ----------------------------------------------------------------------------
    def info(self) -> dict[str, Any]:
        """What the cache holds: folder, compiler, entries (key fields, size, build times)."""
        entries = []
        for manifest in sorted(self._folder().glob("*.json")):
            try:
                e = json.loads(manifest.read_text())
                lib = self._folder() / e["library"]
                k = e["key"]["key"]
                entries.append({"entry": manifest.stem[:16], "kind": k.get("kind"),
                                "n_knots": k.get("n_knots"),
                                "subsamples": k.get("subsamples"),
                                "casadi": e["key"].get("casadi"), "created": e.get("created"),
                                "compile_s": e.get("compile_s"),
                                "bytes": lib.stat().st_size if lib.exists() else 0,
                                "intact": lib.exists() and _sha256(lib) == e.get("sha256")})
            except (OSError, ValueError, KeyError, TypeError):
                entries.append({"entry": manifest.stem[:16], "intact": False})
        command = self.compiler_command()
        values = sorted((self.root / "values").glob("*.json"))
        return {"folder": str(self.root), "enabled": self.enabled,
                "compiler": None if command is None else " ".join(command),
                "flags": list(self.flags), "build": self.build,
                "building": self.builds_in_progress() if self._folder().is_dir() else 0,
                "entries": entries,
                "bytes": int(sum(int(e.get("bytes", 0)) for e in entries)),
                "values": len(values)}

    def describe(self) -> str:
        """:meth:`info` as lines of text for a terminal."""
        i = self.info()
        lines = [f"solver cache: {i['folder']} ({'on' if i['enabled'] else 'off'}, "
                 f"compiler {i['compiler'] or 'none'} {' '.join(i['flags'])})",
                 f"  {len(i['entries'])} entr{'y' if len(i['entries']) == 1 else 'ies'}, "
                 f"{i['bytes'] / 1e6:.1f} MB; {i['values']} stored "
                 f"value{'' if i['values'] == 1 else 's'}"
                 + (f"; {i['building']} compiling now" if i["building"] else "")]
        for e in i["entries"]:
            lines.append(f"  {e['entry']}  {e.get('kind') or '?'}  knots {e.get('n_knots')}  "
                         f"subsamples {e.get('subsamples')}  casadi {e.get('casadi')}  "
                         f"compiled in {e.get('compile_s')} s  {e.get('bytes', 0) / 1e6:.1f} MB"
                         f"  {'ok' if e.get('intact') else 'CORRUPT (rebuilt on next use)'}")
        return "\n".join(lines) + "\n"

    def clear(self) -> int:
        """Remove every entry and stored value; returns how many files were removed."""
        n = 0
        for folder in (self._folder(), self.root / "values"):
            if not folder.is_dir():
                continue
            for path in folder.iterdir():
                if path.is_dir():
                    shutil.rmtree(path, ignore_errors=True)
                else:
                    path.unlink(missing_ok=True)
                n += 1
        return n


@contextlib.contextmanager
def cache_folder(path: str | os.PathLike | None) -> Iterator[SolverCache]:
    """The environment's cache, with its folder set to ``path`` (if given) for the duration.

    The folder is passed on through the environment (``QFP_CACHE_DIR``), so every solver
    built meanwhile, in this process or in worker processes it starts, uses it.
    """
    old = os.environ.get(ENV_DIR)
    if path is not None:
        os.environ[ENV_DIR] = str(Path(path).expanduser().absolute())
    try:
        yield SolverCache.from_environment()
    finally:
        if path is not None:
            if old is None:
                os.environ.pop(ENV_DIR, None)
            else:
                os.environ[ENV_DIR] = old


def source_digests(*files: str | os.PathLike) -> list[str]:
    """SHA-256 (hex) of each source file, for a key that changes with the code it names."""
    return [_sha256(Path(f)) for f in files]


def _keyed(full: Mapping[str, Any]) -> tuple[str, dict]:
    """SHA-256 (hex) of a key's canonical JSON, and the key as JSON reads it back (what a
    stored manifest is compared with)."""
    text = json.dumps(full, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest(), json.loads(text)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


class _Lock:
    """An exclusive advisory lock on ``path`` (POSIX ``flock``; no-op where unavailable).

    The lock belongs to the open file, so a child process given the descriptor
    (:meth:`fds`) keeps holding it after this process closes its own (:meth:`close`).
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fd: int | None = None

    def acquire(self, block: bool = True) -> bool:
        """Take the lock; with ``block=False`` return False at once if another holds it."""
        try:
            import fcntl
        except ImportError:  # not POSIX: concurrent builders still never clash (renames)
            return True
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if block else fcntl.LOCK_NB))
        except BlockingIOError:
            os.close(fd)
            return False
        except BaseException:
            os.close(fd)
            raise
        self._fd = fd
        return True

    def fds(self) -> tuple[int, ...]:
        """The descriptor that holds the lock (empty where locks are not available)."""
        return () if self._fd is None else (self._fd,)

    def release(self) -> None:
        """Unlock (for every process that shares the open file) and close."""
        if self._fd is not None:
            import fcntl

            fcntl.flock(self._fd, fcntl.LOCK_UN)
            self.close()

    def close(self) -> None:
        """Close this process's descriptor without unlocking the open file."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> _Lock:
        self.acquire()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.release()


def _install(folder: Path, digest: str, full: Mapping[str, Any], out: Path, source: Path, *,
             generate_s: float, compile_s: float) -> Path:
    """Move the compiled ``out`` into ``folder`` under its content's name, then its manifest
    (both atomic renames), and remove the key's older libraries; the installed library."""
    sha = _sha256(out)
    lib = folder / f"{digest}-{sha[:16]}.so"
    os.replace(out, lib)
    entry = {"key": full, "library": lib.name, "sha256": sha,
             "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
             "generate_s": round(generate_s, 3), "compile_s": round(compile_s, 3),
             "source_bytes": source.stat().st_size}
    tmp_manifest = out.parent / "manifest.json"
    tmp_manifest.write_text(json.dumps(entry, indent=1, sort_keys=True))
    os.replace(tmp_manifest, folder / f"{digest}.json")
    for old in folder.glob(f"{digest}-*.so"):
        if old != lib:
            old.unlink(missing_ok=True)
    return lib


def _compile_job(job_file: Path) -> int:
    """The background builder: compile and install the job :meth:`SolverCache.library` wrote
    (its folder is removed either way); the exit code."""
    tmp = job_file.parent
    try:
        job = json.loads(job_file.read_text())
        t0 = time.perf_counter()
        subprocess.run(job["args"], check=True, capture_output=True,
                       timeout=_COMPILE_TIMEOUT_S)
        _install(Path(job["folder"]), job["digest"], job["key"], Path(job["out"]),
                 Path(job["source"]), generate_s=float(job["generate_s"]),
                 compile_s=time.perf_counter() - t0)
        return 0
    except (OSError, ValueError, KeyError, subprocess.SubprocessError):
        return 1
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(_compile_job(Path(sys.argv[1])))
