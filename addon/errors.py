"""Domain errors: what the user did wrong, as opposed to bugs.

Operators catch ``UserError`` once at their boundary (``reports_user_errors``) and turn it into
``self.report``; the command line prints it on stderr and exits 1. Anything else is a bug and keeps its traceback.
"""
import functools


class UserError(Exception):
    """A problem the user can fix; the message says what and how."""


def _cancelled_on_user_error(operator, method, *args):
    try:
        return method(operator, *args)
    except UserError as exc:
        operator.report({'ERROR'}, str(exc))
        return {'CANCELLED'}


def reports_user_errors(method):
    """Decorate an operator's ``execute``, ``invoke`` or ``modal``: a UserError it raises is
    reported as the operator's error and the operator is cancelled; other exceptions propagate."""
    # Blender registers an operator only when execute takes (self, context) and invoke and modal
    # (self, context, event), so the wrapper takes the method's own arguments, not *args.
    if method.__code__.co_argcount == 2:
        def operator_method(self, context):
            return _cancelled_on_user_error(self, method, context)
    else:
        def operator_method(self, context, event):
            return _cancelled_on_user_error(self, method, context, event)
    return functools.wraps(method)(operator_method)
