"""Writing a file so that a failure leaves the previous one as it was, and one writer at a time.

Every output (a .blend, a video, a feature file, a report) is written to a temporary file beside
its target (the same file system, so the last step is a rename), flushed to the disk, checked (a
text read back, a .blend's block structure walked, a video's frames counted), and only then renamed
over the target: on a full disk, a bad path or an interrupted write, the target is untouched and the
error says so. A lock file beside the target (``.NAME.lock``, held with ``flock``) keeps two
commands writing the same output from interleaving: the second waits for the first.
"""
import contextlib
import os
import struct
import time
import uuid

from .errors import UserError

try:
    import fcntl
except ImportError:  # Windows: the lock is the lock file's exclusive creation alone
    fcntl = None

# How long a write waits for another command writing the same output before it refuses.
LOCK_WAIT_S = 60.0
_LOCK_POLL_S = 0.05
# A .blend's first bytes: Blender's own header, or the zstd frame a compressed one starts with.
_BLEND_MAGIC = b"BLENDER"
_ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
_ZSTD_SEEKABLE_MAGIC = 0x8F92EAB1
_ZSTD_SKIPPABLE_MAGIC = 0x184D2A5E


# The outputs written whole so far in this process, for a command stopped after writing some.
written = []


class _Unfinished(OSError):
    """A written file failed its check: what was read back is not what should have been written."""


def _temporary_name(path):
    """A name beside ``path`` that no one else uses, ending in its extension (the video writer and
    Blender go by it)."""
    folder, name = os.path.split(path)
    return os.path.join(folder, f".{name}.{os.getpid()}-{uuid.uuid4().hex[:8]}.part{os.path.splitext(name)[1]}")


@contextlib.contextmanager
def output_lock(path, wait_s=None):
    """Hold the lock of the output ``path`` (``.NAME.lock`` beside it) for the block; UserError when
    another command holds it for longer than ``wait_s`` (default LOCK_WAIT_S)."""
    wait_s = LOCK_WAIT_S if wait_s is None else wait_s
    folder, name = os.path.split(os.path.abspath(path))
    lock = os.path.join(folder, f".{name}.lock")
    deadline = time.monotonic() + wait_s
    while True:
        handle = _try_lock(lock)
        if handle is not None:
            break
        if time.monotonic() > deadline:
            raise UserError(f"Another command has been writing '{path}' for over {wait_s:g} s (it holds {lock}): wait for it "
                            "to finish or choose another output; if none is running, delete that lock file")
        time.sleep(_LOCK_POLL_S)
    try:
        yield
    finally:
        # Removed while held: a command that opened it meanwhile finds it gone and opens a new one.
        with contextlib.suppress(OSError):
            os.remove(lock)
        os.close(handle)


def _try_lock(lock):
    """The open, locked lock file's descriptor, or None while another command holds it."""
    if fcntl is None:
        try:
            return os.open(lock, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            return None
    handle = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        # The holder before removed the file after we opened it: this lock is on a file no one sees.
        if os.fstat(handle).st_ino == os.stat(lock).st_ino:
            return handle
    except OSError:  # held (BlockingIOError), or removed between the lock and the stat
        pass
    os.close(handle)
    return None


@contextlib.contextmanager
def replacing(path, what, check=None):
    """Write ``path`` whole or not at all: the block writes the temporary file it is given, beside
    ``path``; ``check(temporary)`` (raising OSError) verifies it; then it is renamed over ``path``,
    all under the output's lock. UserError naming ``what`` and the reason when it cannot be written,
    with any file already at ``path`` left as it was."""
    path = os.path.abspath(path)
    with output_lock(path):
        temporary = _temporary_name(path)
        try:
            yield temporary
            if not os.path.isfile(temporary):
                raise _Unfinished(f"nothing was written to {temporary}")
            if check is not None:
                check(temporary)
            os.replace(temporary, path)
            written.append(path)
        except OSError as exc:
            kept = " (the file already there is unchanged)" if os.path.exists(path) else ""
            raise UserError(f"Cannot write {what} '{path}' ({exc.strerror or exc}){kept}: free some space or choose another "
                            "place") from None
        finally:
            # Blender writes 'NAME@' first and renames it: that one is removed too when the save failed.
            for left in (temporary, temporary + "@"):
                if os.path.exists(left):
                    os.remove(left)


def write_text(path, text, what="the file"):
    """Write ``text`` (UTF-8) to ``path`` whole or not at all (``replacing``), read back and compared."""
    data = text.encode("utf-8")

    def same(temporary):
        with open(temporary, "rb") as f:
            if f.read() != data:
                raise _Unfinished(f"what was read back from {temporary} differs from what was written")

    with replacing(path, what, same) as temporary:
        with open(temporary, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())


def read_text(path, what, fix):
    """The UTF-8 text of the file at ``path`` (a byte-order mark dropped); UserError naming ``what``
    (e.g. "feature file") when it cannot be read, and ``fix`` (what to give instead) when it is not text."""
    try:
        with open(path, encoding="utf-8-sig") as f:
            return f.read()
    except OSError as exc:
        raise UserError(f"Cannot read {what} '{path}' ({exc})") from None
    except UnicodeDecodeError:
        raise UserError(f"{what[:1].upper()}{what[1:]} '{path}' is not UTF-8 text: {fix}") from None


def save_blend(bpy, path, what="the scene"):
    """Save the open file as ``path`` whole or not at all (``replacing``): Blender saves a copy under
    the temporary name beside it (relative paths remapped to that folder, the open file's own path
    kept), whose block structure is walked before it is renamed over ``path``."""
    with replacing(path, what, check_blend) as temporary:
        try:
            bpy.ops.wm.save_as_mainfile(filepath=temporary, copy=True)
        except RuntimeError as exc:
            raise OSError(" ".join(str(exc).split())) from None  # Blender's message runs over several lines
        with open(temporary, "rb") as f:
            os.fsync(f.fileno())


def check_blend(path):
    """OSError unless ``path`` is a whole .blend file: its blocks run from the header to the end
    block ('ENDB') and the file ends there; a compressed one (zstd, Blender's seekable format)
    has the frames its seek table lists, filling the file."""
    with open(path, "rb") as f:
        data = f.read()
    if data.startswith(_BLEND_MAGIC):
        _check_blocks(path, data)
    elif data.startswith(_ZSTD_MAGIC):
        _check_zstd_frames(path, data)
    else:
        raise _Unfinished(f"{path} is not a .blend file (it starts with {data[:8]!r})")


def _check_blocks(path, data):
    # 'BLENDER-v405' (4.x): 24-byte block headers, 32-bit lengths at 4; 'BLENDER17-01v0502' (5.x):
    # 32-byte headers, 64-bit lengths at 16. Only 64-bit little-endian files are written today.
    if data[7:9] == b"17":
        offset, head, length_at, length_format = 17, 32, 16, "<q"
    elif data[7:9] == b"-v":
        offset, head, length_at, length_format = 12, 24, 4, "<i"
    else:
        raise _Unfinished(f"{path} has a .blend header this add-on does not know ({data[:17]!r})")
    while offset + head <= len(data):
        code = data[offset:offset + 4]
        (length,) = struct.unpack_from(length_format, data, offset + length_at)
        if length < 0:
            break
        offset += head + length
        if code == b"ENDB":
            if offset == len(data):
                return
            break
    raise _Unfinished(f"{path} is cut short or damaged: its blocks do not end where the file does")


def _check_zstd_frames(path, data):
    if len(data) < 9:
        raise _Unfinished(f"{path} is cut short")
    count, descriptor, magic = struct.unpack_from("<IBI", data, len(data) - 9)
    entry = 12 if descriptor & 0x80 else 8
    table = 8 + count * entry + 9
    if magic != _ZSTD_SEEKABLE_MAGIC or table > len(data) or \
            struct.unpack_from("<I", data, len(data) - table)[0] != _ZSTD_SKIPPABLE_MAGIC:
        raise _Unfinished(f"{path} is cut short or damaged: its compressed frames' table is missing")
    offset = 0
    for i in range(count):
        if data[offset:offset + 4] != _ZSTD_MAGIC:
            break
        offset += struct.unpack_from("<I", data, len(data) - table + 8 + i * entry)[0]
    else:
        if offset + table == len(data):
            return
    raise _Unfinished(f"{path} is cut short or damaged: its compressed frames do not fill the file")


def check_video(frames):
    """A ``replacing`` check: the video at the temporary path has ``frames`` frames (OpenCV's count)."""
    def check(temporary):
        import cv2

        written = cv2.VideoCapture(temporary)
        count = int(written.get(cv2.CAP_PROP_FRAME_COUNT)) if written.isOpened() else 0
        written.release()
        if count != frames:
            raise _Unfinished(f"the video encoder wrote {count} of {frames} frames")
    return check


def scene_files(bpy, scene_path=None):
    """(role, path) of the files the open scene reads: the .blend itself (``scene_path``, default
    the open file), each movie clip, image, sound and linked library with a file."""
    found = [("input scene", scene_path or bpy.data.filepath)]
    for kind, items in (("movie of clip", bpy.data.movieclips), ("image", bpy.data.images), ("sound", bpy.data.sounds),
                        ("library", bpy.data.libraries)):
        for item in items:
            if getattr(item, "source", 'FILE') in {'FILE', 'SEQUENCE', 'MOVIE'} and item.filepath and not getattr(item, "packed_file", None):
                found.append((f"{kind} '{item.name}'", bpy.path.abspath(item.filepath, library=item.library)))
    return found


def _same_file(a, b):
    try:
        return os.path.samefile(a, b)  # hard links and case-insensitive names too
    except OSError:  # one of them does not exist yet
        return os.path.realpath(os.path.abspath(a)) == os.path.realpath(os.path.abspath(b))


def check_outputs(outputs, inputs=()):
    """Refuse, before any work, outputs that cannot be written or would destroy a file in use.

    outputs, inputs: (role, path), e.g. ("--output", "solved.blend"), ("movie of clip 'walk'",
    path); a None or empty path is left out. An output is refused when its folder does not exist or
    cannot be written, when it is a folder, when it is one of the inputs, or another output; the
    message names both."""
    outputs = [(role, path) for role, path in outputs if path]
    inputs = [(role, path) for role, path in inputs if path]
    for i, (role, path) in enumerate(outputs):
        directory = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(directory):
            raise UserError(f"Folder '{directory}' does not exist: create it or choose another {role}")
        if os.path.isdir(path):
            raise UserError(f"{role} '{path}' is a folder: give a file name in it")
        if not os.access(directory, os.W_OK):
            raise UserError(f"Folder '{directory}' cannot be written to: choose another {role}")
        for other_role, other in inputs + outputs[:i]:
            if _same_file(path, other):
                raise UserError(f"{role} '{path}' is also the {other_role} ('{other}'), which writing it would destroy: "
                                f"choose another {role}")
