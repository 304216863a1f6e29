"""Domain errors: what the user did wrong, as opposed to bugs.

Operators catch ``UserError`` once at their boundary (``reports_user_errors``) and turn it into
``self.report``; the command line prints it on stderr and exits 1. Anything else is a bug: at the
same boundaries it is said in one line, with its traceback written to a log file (``logged``).
"""
import functools
import os
import sys
import tempfile
import time
import traceback

# A bug's one-line summary quotes at most this much of its message (some carry whole arrays).
_MESSAGE_CHARS = 300


class UserError(Exception):
    """A problem the user can fix; the message says what and how."""


def logged(where) -> str:
    """For the exception being handled, a bug: its traceback written to a log file, and one
    sentence naming it and the file, for a report or stderr."""
    kind, exc, _ = sys.exc_info()
    text = str(exc)
    text = text if len(text) <= _MESSAGE_CHARS else text[:_MESSAGE_CHARS] + " ..."
    # Not the package's own name: a folder of that name in the working directory would shadow the
    # package for 'python -m video_animation_studio' run from the temporary directory.
    folder = os.path.join(tempfile.gettempdir(), "video-animation-studio-logs")
    path = os.path.join(folder, f"{where.replace(' ', '-')}-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}.log")
    try:
        os.makedirs(folder, exist_ok=True)
        with open(path, "w", encoding="utf-8") as log:
            log.write(traceback.format_exc())
        told = f"the traceback is in {path}"
    except OSError as error:
        told = f"its traceback could not be written to {path} ({error})"
    return f"internal error in {where} ({kind.__name__}: {text}); {told}. Please report it with that file"


def _cancelled_on_error(operator, method, *args):
    try:
        return method(operator, *args)
    except UserError as exc:
        operator.report({'ERROR'}, str(exc))
        return {'CANCELLED'}
    except Exception:  # noqa: BLE001 - a bug: said in one line, its traceback logged
        operator.report({'ERROR'}, logged(type(operator).bl_idname))
        return {'CANCELLED'}


def reports_user_errors(method):
    """Decorate an operator's ``execute``, ``invoke`` or ``modal``: a UserError it raises is
    reported as the operator's error and the operator is cancelled; any other exception (a bug) is
    reported in one line naming its log file (``logged``), and the operator cancelled too."""
    # Blender registers an operator only when execute takes (self, context) and invoke and modal
    # (self, context, event), so the wrapper takes the method's own arguments, not *args.
    if method.__code__.co_argcount == 2:
        def operator_method(self, context):
            return _cancelled_on_error(self, method, context)
    else:
        def operator_method(self, context, event):
            return _cancelled_on_error(self, method, context, event)
    return functools.wraps(method)(operator_method)
