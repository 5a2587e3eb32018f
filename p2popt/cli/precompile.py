"""p2popt's own modules compiled on the other core while the command line's process imports its libraries.

Where Python writes no bytecode cache (``PYTHONDONTWRITEBYTECODE``, ``sys.dont_write_bytecode``) and
p2popt's modules have none (a source tree), every command compiles the ~40 modules it imports from
source: ~0.15 CPU-s of the quickstart's ~1.7 s, on its serial path. :func:`start` forks a helper process
at the start of the command (before NumPy's import), at the lowest priority (it runs on idle cycles): it
compiles the command's modules in the order the command is likely to import them (:func:`module_order`:
its module's imports, depth first, as they appear in the sources, then what its functions import) and
sends each code object (``marshal``) through a pipe with the hash of the source bytes it compiled
(:func:`importlib.util.source_hash`). This process's imports of p2popt modules go through a source loader
(:class:`PrecompiledLoader`, by a path hook for p2popt's folders) that takes a module's code from the
helper when the hash of the source it read is the one the helper compiled, waits (at most :data:`WAIT_S`)
for the one the helper is compiling at that moment, and compiles any other itself: the same code objects
(the helper runs the same interpreter, ``compile(source, path, "exec", dont_inherit=True)`` as the import
system does), nothing written to disk. Processes forked later (workers) keep the code received by their
fork and compile the rest themselves; they never read the pipe. :meth:`Precompiler.stop` ends the helper
and removes the path hook (the command line does it when the command returns).
"""

from __future__ import annotations

import marshal
import os
import re
import select
import signal
import struct
import sys
import time
from collections.abc import Callable, Iterator
from importlib.machinery import (
    BYTECODE_SUFFIXES,
    EXTENSION_SUFFIXES,
    SOURCE_SUFFIXES,
    ExtensionFileLoader,
    FileFinder,
    SourceFileLoader,
    SourcelessFileLoader,
)
from importlib.util import cache_from_source, source_hash
from pathlib import Path

__all__ = ["PrecompiledLoader", "Precompiler", "module_order", "start"]

#: p2popt's package folder.
ROOT = Path(__file__).resolve().parents[1]

#: An import statement of a p2popt module (``import p2popt.x``, ``from p2popt.x import a, b``), with its
#: indentation (none: at the module's import; else mostly inside a function, imported when it runs).
_IMPORT = re.compile(
    r"([ \t]*)(?:from[ \t]+(p2popt(?:\.\w+)*)[ \t]+import[ \t]+\(?([\w \t,]*)|import[ \t]+(p2popt(?:\.\w+)*))"
)

#: A registry entry naming a p2popt module (``"p2popt.x:Name"``, imported when the entry is used).
_ENTRY = re.compile(r"[\"'](p2popt(?:\.\w+)+):\w+[\"']")

#: Niceness the helper adds to its own: it runs on idle cycles and yields to everything else.
NICE = 19

#: Longest wait for the module the helper is compiling when the import needs it [s] (it takes ~2-20 ms;
#: starved by other processes, the importer compiles it itself after this).
WAIT_S = 0.05

#: Longest wait of the helper on a full pipe [s]: it then ends (the importer no longer reads it).
PATIENCE_S = 2.0

# a record on the pipe: kind (b"B" begun compiling, b"C" code), path length, code length, source hash
_HEADER = struct.Struct("<cIQ8s")


def _module_file(name: str) -> Path | None:
    """The source file of p2popt module ``name`` (a package's ``__init__.py``), or ``None``."""
    parts = name.split(".")[1:]
    base = ROOT.joinpath(*parts)
    for path in (base / "__init__.py", base.with_suffix(".py") if parts else None):
        if path is not None and path.is_file():
            return path
    return None


def _imports(path: Path) -> Iterator[tuple[bool, str]]:
    """``(at_import, module)`` for each p2popt module a source names in an import statement or a registry
    entry, in order; ``at_import``: an unindented import statement (run when the module is imported).
    """
    for line in path.read_text(encoding="utf-8").splitlines():
        if "p2popt" not in line:
            continue
        m = _IMPORT.match(line)
        if m is not None:
            indent, base, names, plain = m.groups()
            if base is None:
                yield not indent, plain
                continue
            yield not indent, base
            for child in re.split(r"[\s,()]+", names):
                if child and _module_file(f"{base}.{child}") is not None:
                    yield not indent, f"{base}.{child}"
        for entry in _ENTRY.findall(line):
            yield False, entry


def module_order(name: str) -> Iterator[Path]:
    """The source files of p2popt module ``name`` and of the p2popt modules it may import, in the order its
    import and use would first need them: the modules imported at its import (unindented import
    statements, depth first as they appear, each after its packages), then those its functions import and
    its registry entries name, each with what it imports at its import, in the order they appear. A module
    imported only through a computed name is not found (its importer compiles it).
    """
    seen: set[str] = set()
    later: list[str] = []

    def visit(mod: str) -> Iterator[Path]:
        parts = mod.split(".")
        for k in range(1, len(parts) + 1):  # the packages first
            sub = ".".join(parts[:k])
            if sub in seen:
                continue
            seen.add(sub)
            path = _module_file(sub)
            if path is None:
                return
            yield path
            for at_import, target in _imports(path):
                if at_import:
                    yield from visit(target)
                else:
                    later.append(target)

    yield from visit(name)
    for mod in later:  # grows while it is read
        yield from visit(mod)


def _send(fd: int, data: bytes) -> bool:
    """Write ``data`` whole to the helper's non-blocking pipe end; ``False`` when it stayed full for
    :data:`PATIENCE_S` (the importer no longer reads it).
    """
    view = memoryview(data)
    while view:
        try:
            view = view[os.write(fd, view):]
        except BlockingIOError:
            if not select.select([], [fd], [], PATIENCE_S)[1]:
                return False
    return True


def _compile_all(module: str, fd: int) -> None:
    """The helper's work: compile the sources of :func:`module_order` not imported yet and without a cache
    (the import reads that instead) as the import system does, writing their records; it ends early when
    nobody reads them.
    """
    loaded = {getattr(m, "__file__", None) for m in list(sys.modules.values())}
    for path in module_order(module):
        if str(path) in loaded or os.path.exists(cache_from_source(str(path))):
            continue
        key = str(path).encode()
        if not _send(fd, _HEADER.pack(b"B", len(key), 0, b"\0" * 8) + key):
            return
        data = path.read_bytes()
        code = marshal.dumps(compile(data, str(path), "exec", dont_inherit=True))
        if not _send(fd, _HEADER.pack(b"C", len(key), len(code), source_hash(data)) + key + code):
            return


class Precompiler:
    """The helper process and what this process received from it (see the module's docstring).

    Args:
        module: the p2popt module (a command's) whose sources the helper compiles (:func:`module_order`).
    """

    def __init__(self, module: str) -> None:
        self.owner = os.getpid()
        self.codes: dict[str, tuple[bytes, bytes]] = {}  # path -> (source hash, marshalled code)
        self.current: str | None = None  # the path the helper is compiling
        self.used = 0  # modules whose code this process took from the helper
        self._buffer = bytearray()
        read, write = os.pipe()
        try:  # room for the helper to run ahead of the imports (Linux: up to /proc/sys/fs/pipe-max-size)
            import fcntl

            fcntl.fcntl(write, getattr(fcntl, "F_SETPIPE_SZ", 1031), 1 << 20)
        except OSError:
            pass
        self._pid = os.fork()
        if self._pid == 0:  # the helper: never returns into the caller's code
            code = 0
            try:
                os.close(read)
                signal.signal(signal.SIGINT, signal.SIG_IGN)
                os.nice(NICE)  # idle cycles only: on busy cores the importer compiles what it needs itself
                os.set_blocking(write, False)
                _compile_all(module, write)
            except BaseException:  # noqa: BLE001 - the importer compiles what it does not get
                code = 1
            finally:
                os._exit(code)
        os.close(write)
        self._fd = read
        os.set_blocking(read, False)
        self._done = False  # the helper closed its end
        self._hook: Callable | None = None
        os.register_at_fork(before=self._drain)  # a worker forked later inherits what arrived by then

    def _read(self, block: bool) -> bool:
        """Take the records on the pipe (``block``: wait for the next bytes); whether any bytes came."""
        if self._done or self._pid is None or os.getpid() != self.owner:
            return False
        os.set_blocking(self._fd, block)
        try:
            chunk = os.read(self._fd, 1 << 20)
        except BlockingIOError:
            return False
        finally:
            os.set_blocking(self._fd, False)
        if not chunk:
            self._done, self.current = True, None
            return False
        buf = self._buffer
        buf += chunk
        while len(buf) >= _HEADER.size:
            kind, n_key, n_code, digest = _HEADER.unpack_from(buf)
            end = _HEADER.size + n_key + n_code
            if len(buf) < end:
                break
            key = bytes(buf[_HEADER.size:_HEADER.size + n_key]).decode()
            if kind == b"B":
                self.current = key
            else:
                self.codes[key] = (digest, bytes(buf[_HEADER.size + n_key:end]))
                self.current = None
            del buf[:end]
        return True

    def _drain(self) -> None:
        """Take every record on the pipe now (before a fork: the child inherits the code received)."""
        while self._read(block=False):
            pass

    def code(self, data: bytes, path: str):
        """The code object of source ``data`` at ``path`` from the helper, or ``None`` (compile it)."""
        if os.getpid() == self.owner and self._pid is not None:  # a forked process only keeps what it got
            self._drain()
            deadline = time.perf_counter() + WAIT_S
            while path == self.current:  # the helper is compiling this one: wait for it (a while)
                left = deadline - time.perf_counter()
                if left <= 0 or not select.select([self._fd], [], [], left)[0] or not self._read(block=False):
                    break
        got = self.codes.get(path)
        if got is None or got[0] != source_hash(data):
            return None
        self.used += 1
        return marshal.loads(got[1])

    def install(self) -> None:
        """Put this process's imports of p2popt modules through :class:`PrecompiledLoader`."""
        make = FileFinder.path_hook(
            (ExtensionFileLoader, EXTENSION_SUFFIXES),
            (_loader_class(self), SOURCE_SUFFIXES),
            (SourcelessFileLoader, BYTECODE_SUFFIXES),
        )
        root = str(ROOT)

        def hook(path: str):
            if path == root or path.startswith(root + os.sep):
                return make(path)
            raise ImportError("not a p2popt folder")

        self._hook = hook
        sys.path_hooks.insert(0, hook)
        self._forget_finders()

    def _forget_finders(self) -> None:
        root = str(ROOT)
        for path in [p for p in sys.path_importer_cache if p == root or p.startswith(root + os.sep)]:
            del sys.path_importer_cache[path]

    def stop(self) -> None:
        """End the helper (if it still runs), reap it, close the pipe and remove the path hook."""
        if self._hook is not None:
            if self._hook in sys.path_hooks:
                sys.path_hooks.remove(self._hook)
            self._hook = None
            self._forget_finders()
        if self._pid is None or os.getpid() != self.owner:
            return
        pid, self._pid = self._pid, None
        self.codes.clear()
        os.close(self._fd)
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        try:
            os.waitpid(pid, 0)
        except ChildProcessError:
            pass


def _loader_class(pre: Precompiler) -> type:
    class PrecompiledLoaderOf(PrecompiledLoader):
        precompiler = pre

    return PrecompiledLoaderOf


class PrecompiledLoader(SourceFileLoader):
    """A source loader whose compile step takes the helper's code object when it is for the same source
    bytes (:meth:`Precompiler.code`), else compiles as usual. Subclassed per :class:`Precompiler`.
    """

    precompiler: Precompiler | None = None

    def source_to_code(self, data, path, *, _optimize=-1):  # noqa: D102 - SourceLoader's
        pre = self.precompiler
        if pre is not None and _optimize == -1 and isinstance(data, bytes | bytearray):
            code = pre.code(bytes(data), path)
            if code is not None:
                return code
        return super().source_to_code(data, path, _optimize=_optimize)


def start(module: str) -> Precompiler | None:
    """A :class:`Precompiler` of p2popt module ``module`` (a command's) and what it imports, installed; or
    ``None`` where it would not pay: bytecode is written (the imports read caches), the platform does not
    fork (Linux only, as :func:`p2popt.parallel.can_fork`) or has one core. The helper runs at the lowest
    priority (:data:`NICE`), so on busy cores it takes little from other processes (and gives little).
    """
    if not sys.dont_write_bytecode or not sys.platform.startswith("linux") or (os.cpu_count() or 1) < 2:
        return None
    pre = Precompiler(module)
    pre.install()
    return pre
