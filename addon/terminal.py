"""Where the command line's own lines go while a command runs: summaries to the terminal's stdout,
progress and errors to stderr, and everything else Blender writes to its log.

Blender writes its operators' reports ("Info: Saved copy as ...") through Python's ``sys.stdout``,
so ``cli.blender_output_to`` points ``sys.stdout`` at the log and keeps the terminal's stdout
here, for ``say``.
"""
import contextlib
import sys

_stdout = None  # the terminal's stdout while a command runs (``summaries_to``); None: sys.stdout


def say(text):
    """A summary line, on the terminal's stdout."""
    print(text, file=_stdout or sys.stdout, flush=True)


def progress(text):
    """A progress line, on stderr."""
    print(text, file=sys.stderr, flush=True)


@contextlib.contextmanager
def summaries_to(stream):
    """``say`` writes to ``stream`` while the block runs."""
    global _stdout
    before, _stdout = _stdout, stream
    try:
        yield
    finally:
        _stdout = before
