"""Feature lines that follow the video: pyramidal Lucas-Kanade on the clip's own frames.

This package never imports ``bpy``: it needs only ``cv2`` and ``numpy``, so it runs and is tested
without Blender; the operator in ``ops_track`` converts between the data model and the plain
arrays used here. Image coordinates are pixels with the origin at the top-left corner of the image
(the solver's and the feature file's convention; ``frames`` says how they meet OpenCV's).

How a line is tracked: it is sampled at ``points_per_line`` points; every point of every line is
moved from frame to frame by one ``calcOpticalFlowPyrLK`` call, checked by tracking it back
(forward-backward error) and by its appearance (its patch, in the line's own frame, against the
same patch on the drawn frame: a point that slid onto a limb passing in front no longer looks the
same), and a line is fitted robustly to the points that survive (starting from the line through
the pair of points the others agree with best), keeping each point's fraction along the line
(which an affine motion of the limb preserves). Lines that share a joint (a bone's tail and its
child's head) can be tied together: a line dragged off the joint is put back on the estimate its
partners agree on. Each drawn line starts a forward track and a backward track; a
track that reaches the line's next drawn frame far from the drawn line loses confidence over the
whole stretch it covered. Between two drawn lines the two tracks are blended, weighted by how near
each one's start is and by its confidence (and shared joints are set to what their lines' tracks
agree on).

Modules: ``frames`` (the video's frames, ``FrameSource``, and sampling them), ``settings``
(``TrackSettings``), ``lines`` (sampling a line, fitting one to points, snapping it to edges),
``motion`` (a predicted motion), ``joints`` (endpoints that are one joint, and their consensus),
``line_tracker`` (``LineTracker`` and its ``TrackResult``).
"""
from .frames import FrameSource
from .line_tracker import LineTracker, TrackResult
from .lines import fit_lines, line_params, points_on_lines, snap_to_edges
from .motion import similarity_motion
from .settings import TrackSettings

__all__ = [
    "FrameSource", "LineTracker", "TrackResult", "TrackSettings",
    "fit_lines", "line_params", "points_on_lines", "snap_to_edges", "similarity_motion",
]
