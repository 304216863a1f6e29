"""One call run in a second Python process while this one works on (Solve Both Ways' second pass).

The call and its result go through pipes, pickled. The other process imports the solver's
package under the dotted name it has here: for an extension Blender installed that is
``bl_ext.<repository>.<package>``, whose parents exist only in Blender's process, so they are made
there as empty namespaces and the package is loaded from its own folder. Where no second process
can be had (no Python interpreter beside this one, arguments that do not pickle, a process that
cannot start or fails), ``start`` returns None or ``Running.result`` raises ``Unavailable``, and
the caller makes the call itself.
"""
from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
import threading

__all__ = ["Unavailable", "Running", "start"]

# What the other process runs: argv[1] the package's dotted name, argv[2] its folder, argv[3] this
# process's module path (JSON), argv[4] its NumPy's version; the call on stdin. It starts isolated
# (-I: no PYTHONPATH, no user site) on this process's path, and refuses another NumPy than this
# one's, so that its solve is this one's to the last bit.
_BOOT = r"""
import importlib, importlib.util, json, os, pickle, sys, traceback, types
package, root, path, version = sys.argv[1], sys.argv[2], json.loads(sys.argv[3]), sys.argv[4]
sys.path[:] = path
import numpy
if numpy.__version__ != version:
    sys.exit(f"NumPy {numpy.__version__} here, {version} in the process that asked")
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
try:
    name, qualname, args, kwargs = pickle.loads(sys.stdin.buffer.read())
    function = importlib.import_module(name)
    for attribute in qualname.split("."):
        function = getattr(function, attribute)
    answer = pickle.dumps(("ok", function(*args, **kwargs)), protocol=pickle.HIGHEST_PROTOCOL)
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
    """A call under way in the other process; ``result`` waits for it, ``cancel`` stops it."""

    def __init__(self, process, payload):
        self._process = process
        self._answer = self._errors = b""
        self._failure = None
        self._talk = threading.Thread(target=self._communicate, args=(payload,), daemon=True)
        self._talk.start()

    def _communicate(self, payload):
        try:
            self._answer, self._errors = self._process.communicate(payload)
        except (OSError, ValueError) as exc:
            self._failure = exc

    def finished(self, timeout=None) -> bool:
        """True once the call has ended (waiting up to ``timeout`` seconds for it)."""
        self._talk.join(timeout)
        return not self._talk.is_alive()

    def result(self):
        """The call's return value; ``Unavailable`` when the process did not give one."""
        self._talk.join()
        if self._failure is not None:
            raise Unavailable(f"the other process could not be reached ({self._failure})")
        if self._process.returncode != 0 or not self._answer:
            last = self._errors.decode("utf-8", "replace").strip().splitlines()[-1:] or ["no message"]
            raise Unavailable(f"the other process ended with status {self._process.returncode} ({last[0]})")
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
        self._talk.join()


def _interpreter():
    """This process's Python interpreter, or None: inside Blender ``sys.executable`` is the Python
    it bundles (never Blender itself, which would start a second Blender)."""
    executable = sys.executable
    if not executable or not os.path.isfile(executable) or not os.path.basename(executable).lower().startswith("python"):
        return None
    return executable


def start(function, *args, **kwargs):
    """``function(*args, **kwargs)`` started in another process (a module-level function of this
    package or the standard library), or None when it cannot be."""
    executable = _interpreter()
    if executable is None:
        return None
    try:
        payload = pickle.dumps((function.__module__, function.__qualname__, args, kwargs), protocol=pickle.HIGHEST_PROTOCOL)
    except (pickle.PicklingError, TypeError, AttributeError):
        return None
    try:
        import numpy

        process = subprocess.Popen([executable, "-I", "-c", _BOOT, _PACKAGE, _ROOT, json.dumps(sys.path), numpy.__version__],
                                   stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                   creationflags=getattr(subprocess, "CREATE_NO_WINDOW", 0))
    except OSError:
        return None
    return Running(process, payload)
