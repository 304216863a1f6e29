"""One call run in a second Python process while this one works on (Solve Both Ways' second pass).

The call and its result go through pipes, pickled; its progress, when it takes a ``progress``
callback, comes back line by line on the other process's stderr. The other process imports the
solver's package under the dotted name it has here: for an extension Blender installed that is
``bl_ext.<repository>.<package>``, whose parents exist only in Blender's process, so they are made
there as empty namespaces and the package is loaded from its own folder. Where no second process
can be had (one core, no Python interpreter beside this one, arguments that do not pickle, a
process that cannot start or fails), ``start`` returns None or ``Running.result`` raises
``Unavailable``, and the caller makes the call itself.
"""
from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
import threading

__all__ = ["Unavailable", "Running", "start", "PROGRESS"]

# The first word of a progress line on the other process's stderr ("vas-progress done total", as _BOOT writes it).
PROGRESS = "vas-progress"

# What the other process runs: argv[1] the package's dotted name, argv[2] its folder, argv[3] this
# process's module path (JSON), argv[4] its NumPy's version and file; the call on stdin. It starts
# isolated (-I: no PYTHONPATH, no user site) on this process's path, and refuses another NumPy than
# this one's, so that its solve is this one's to the last bit.
_BOOT = r"""
import importlib, importlib.util, json, os, pickle, sys, traceback, types
package, root, path, numpy_of = sys.argv[1], sys.argv[2], json.loads(sys.argv[3]), json.loads(sys.argv[4])
sys.path[:] = path
import numpy
if [numpy.__version__, os.path.realpath(numpy.__file__)] != numpy_of:
    sys.exit(f"NumPy {numpy.__version__} at {numpy.__file__} here, {numpy_of} in the process that asked")
parts = package.split(".")
for i in range(1, len(parts)):
    parent = types.ModuleType(".".join(parts[:i]))
    parent.__path__ = []
    sys.modules[parent.__name__] = parent
spec = importlib.util.spec_from_file_location(package, os.path.join(root, "__init__.py"), submodule_search_locations=[root])
module = importlib.util.module_from_spec(spec)
sys.modules[package] = module
spec.loader.exec_module(module)
out, sys.stdout = sys.stdout.buffer, sys.stderr


def progress(done, total):
    print("vas-progress %d %d" % (done, total), file=sys.stderr, flush=True)
    return False


try:
    name, qualname, args, kwargs, reports = pickle.loads(sys.stdin.buffer.read())
    function = importlib.import_module(name)
    for attribute in qualname.split("."):
        function = getattr(function, attribute)
    answer = pickle.dumps(("ok", function(*args, **dict(kwargs, progress=progress) if reports else kwargs)),
                          protocol=pickle.HIGHEST_PROTOCOL)
except BaseException:
    answer = pickle.dumps(("error", traceback.format_exc()), protocol=pickle.HIGHEST_PROTOCOL)
out.write(answer)
out.flush()
"""

_PACKAGE = __name__.rsplit(".", 2)[0]
_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


class Unavailable(Exception):
    """The other process did not give the call's result; the message says why."""


class Running:
    """A call under way in the other process: ``progress`` its last (done, total), ``finished``
    and ``result`` wait for it, ``cancel`` stops it."""

    def __init__(self, process, payload):
        self._process = process
        self._answer = b""
        self._errors = []
        self._failure = None
        self.progress = None
        self._threads = [threading.Thread(target=target, daemon=True) for target in (self._send, self._receive, self._listen)]
        self._payload = payload
        for thread in self._threads:
            thread.start()

    def _send(self):
        try:
            with self._process.stdin:
                self._process.stdin.write(self._payload)
        except (OSError, ValueError) as exc:
            self._failure = exc

    def _receive(self):
        try:
            self._answer = self._process.stdout.read()
        except (OSError, ValueError) as exc:
            self._failure = exc

    def _listen(self):
        try:
            for raw in self._process.stderr:
                line = raw.decode("utf-8", "replace").rstrip("\n")
                words = line.split()
                if len(words) == 3 and words[0] == PROGRESS:
                    self.progress = (int(words[1]), int(words[2]))
                else:
                    self._errors.append(line)
        except (OSError, ValueError):
            pass

    def finished(self, timeout=None) -> bool:
        """True once the call has ended (waiting up to ``timeout`` seconds for it)."""
        self._threads[1].join(timeout)
        return not self._threads[1].is_alive()

    def result(self):
        """The call's return value; ``Unavailable`` when the process did not give one."""
        for thread in self._threads:
            thread.join()
        returncode = self._process.wait()
        if self._failure is not None:
            raise Unavailable(f"the other process could not be reached ({self._failure})")
        if returncode != 0 or not self._answer:
            last = self._errors[-1:] or ["no message"]
            raise Unavailable(f"the other process ended with status {returncode} ({last[0]})")
        try:
            status, value = pickle.loads(self._answer)
        except Exception as exc:  # noqa: BLE001 - a result that does not unpickle here is as good as none
            raise Unavailable(f"the other process's result could not be read ({type(exc).__name__}: {exc})") from None
        if status != "ok":
            raise Unavailable(f"the call failed in the other process:\n{value}")
        return value

    def cancel(self):
        """Stop the call (its result is not wanted)."""
        try:
            self._process.kill()
        except OSError:
            pass
        for thread in self._threads:
            thread.join()
        self._process.wait()


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _interpreter():
    """This process's Python interpreter, or None: inside Blender ``sys.executable`` is the Python
    it bundles (never Blender itself, which would start a second Blender); none on one core."""
    executable = sys.executable
    if _cores() < 2 or not executable or not os.path.isfile(executable) \
            or not os.path.basename(executable).lower().startswith("python"):
        return None
    return executable


def start(function, *args, progress=False, **kwargs):
    """``function(*args, **kwargs)`` started in another process (a module-level function of this
    package or the standard library; with ``progress`` it is given a ``progress(done, total)``
    callback whose calls ``Running.progress`` follows), or None when it cannot be."""
    executable = _interpreter()
    if executable is None:
        return None
    try:
        import numpy

        payload = pickle.dumps((function.__module__, function.__qualname__, args, kwargs, progress), protocol=pickle.HIGHEST_PROTOCOL)
        # Only text entries: the import system skips others, and JSON cannot hold them.
        path = json.dumps([p for p in sys.path if isinstance(p, str)])
        numpy_of = json.dumps([numpy.__version__, os.path.realpath(numpy.__file__)])
        process = subprocess.Popen([executable, "-I", "-c", _BOOT, _PACKAGE, _ROOT, path, numpy_of],
                                   stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                   creationflags=getattr(subprocess, "CREATE_NO_WINDOW", 0))
    except Exception:  # noqa: BLE001 - whatever keeps the process from starting, the call is made here instead
        return None
    return Running(process, payload)
