"""The video's frames as the tracker reads them, and OpenCV's pixel convention.

Image coordinates are pixels with the origin at the top-left *corner* of the image (the solver's
and the feature file's convention); OpenCV puts pixel centres on integers, so points are shifted
by ``CV_OFFSET`` on their way in and out of OpenCV.
"""
import collections

import cv2
import numpy as np

from ..errors import UserError

# OpenCV samples images at pixel centres on integer coordinates; ours have them at +0.5.
CV_OFFSET = 0.5


class FrameSource:
    """Grayscale frames of a movie file or image sequence, addressed by scene frame.

    Blender's mapping from a scene frame to the 0-based frame of the file is
    ``scene_frame - frame_start + frame_offset`` (``MovieClip.frame_start``/``frame_offset``); an
    image sequence starts at the file the clip points to, as in Blender. Frames are decoded in
    blocks, in order, so that tracking backwards seeks once per block instead of once per frame;
    the last few blocks stay cached.
    """

    def __init__(self, filepath, *, is_sequence=False, frame_start=1, frame_offset=0, block_frames=24, cached_blocks=3,
                 color=False):
        self.filepath = str(filepath)
        self.color = color  # keep the frames in colour (``image``) rather than grey only
        self.frame_start = frame_start
        self.frame_offset = frame_offset
        self._block_frames = block_frames
        self._cached_blocks = cached_blocks
        self._capture = cv2.VideoCapture(self.filepath, cv2.CAP_IMAGES if is_sequence else cv2.CAP_ANY)
        if not self._capture.isOpened():
            raise UserError(f"OpenCV cannot open the video '{self.filepath}'. Check that the file exists and is a movie or image sequence")
        self._next_index = 0
        self._blocks = collections.OrderedDict()
        first = self._frame_at(0)
        self.size = (first.shape[1], first.shape[0])

    def index(self, scene_frame):
        """0-based frame index in the file for ``scene_frame``."""
        return scene_frame - self.frame_start + self.frame_offset

    def gray(self, scene_frame):
        """(H, W) uint8 grayscale image of ``scene_frame``."""
        image = self.image(scene_frame)
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if self.color and image.ndim == 3 else image

    def image(self, scene_frame):
        """The frame as read: (H, W, 3) BGR when ``color`` (a grey file's frames stay (H, W)), else grey."""
        index = self.index(scene_frame)
        if index < 0:
            raise UserError(f"Scene frame {scene_frame} is before the start of the clip '{self.filepath}' (it starts on frame {self.frame_start - self.frame_offset})")
        return self._frame_at(index)

    def _frame_at(self, index):
        block = index // self._block_frames
        if block not in self._blocks:
            self._blocks[block] = self._read_block(block)
            while len(self._blocks) > self._cached_blocks:
                self._blocks.popitem(last=False)
        self._blocks.move_to_end(block)
        frames = self._blocks[block]
        offset = index - block * self._block_frames
        if offset >= len(frames):
            raise UserError(f"'{self.filepath}' has no frame {index + 1}: it ends after {block * self._block_frames + len(frames)} frames")
        return frames[offset]

    def _read_block(self, block):
        start = block * self._block_frames
        if self._next_index != start:
            self._capture.set(cv2.CAP_PROP_POS_FRAMES, start)
        frames = []
        for _ in range(self._block_frames):
            ok, image = self._capture.read()
            if not ok:
                break
            frames.append(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 and not self.color else image)
        self._next_index = start + len(frames)
        return frames

    def close(self):
        self._capture.release()
        self._blocks.clear()


# cv2.remap's maps must be under 32767 wide: many samples go in rows of this many.
_REMAP_ROW = 4096


def sample(image, xy_px):
    """Bilinear samples of a float32 image at (..., 2) points in our pixel convention."""
    flat = (xy_px.reshape(-1, 2) - CV_OFFSET).astype(np.float32)
    n = len(flat)
    width = min(max(n, 1), _REMAP_ROW)
    grid = np.zeros((-(-max(n, 1) // width) * width, 2), np.float32)  # padded to whole rows
    grid[:n] = flat
    grid = grid.reshape(-1, width, 2)
    values = cv2.remap(image, grid[..., 0], grid[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return values.reshape(-1)[:n].reshape(xy_px.shape[:-1])
