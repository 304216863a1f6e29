"""Domain errors: what the user did wrong, as opposed to bugs.

Operators catch ``UserError`` once at their boundary and turn it into ``self.report``; the command
line prints it on stderr and exits 1. Anything else is a bug and keeps its traceback.
"""


class UserError(Exception):
    """A problem the user can fix; the message says what and how."""
