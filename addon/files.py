"""Writing a file so that a failure leaves the previous one as it was.

The text goes to a temporary file beside the target (the same file system, so the last step is a
rename), is flushed to the disk, read back and compared, and only then renamed over the target:
on a full disk, a bad path or an interrupted write, the target is untouched and the error says so.
"""
import os
import tempfile

from .errors import UserError


def write_text(path, text, what="the file"):
    """Write ``text`` (UTF-8) to ``path`` whole or not at all; UserError naming ``what`` and the
    reason when it cannot be written, with any file already at ``path`` left as it was."""
    path = os.path.abspath(path)
    folder = os.path.dirname(path)
    data = text.encode("utf-8")
    temporary = None
    try:
        handle, temporary = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".part", dir=folder)
        # mkstemp makes the file private; the result gets the mode a plain open would have given it.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)
        with os.fdopen(handle, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        with open(temporary, "rb") as f:
            if f.read() != data:
                raise OSError(f"what was read back from {temporary} differs from what was written")
        os.replace(temporary, path)
        temporary = None
    except OSError as exc:
        kept = " (the file already there is unchanged)" if os.path.exists(path) else ""
        raise UserError(f"Cannot write {what} '{path}' ({exc.strerror or exc}){kept}: free some space or choose another "
                        "folder") from None
    finally:
        if temporary is not None and os.path.exists(temporary):
            os.remove(temporary)
