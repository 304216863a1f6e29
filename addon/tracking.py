"""Feature lines that follow the video: pyramidal Lucas-Kanade on the clip's own frames.

Needs only ``cv2`` and ``numpy`` (never ``bpy``), so it runs and is tested without Blender; the
operator in ``ops_track`` converts between the data model and the plain arrays used here.

Image coordinates are pixels with the origin at the top-left *corner* of the image (the solver's
and the feature file's convention); OpenCV puts pixel centres on integers, so points are shifted
by half a pixel on their way in and out of OpenCV.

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
"""
import collections
import dataclasses

import cv2
import numpy as np

from .errors import UserError

# OpenCV samples images at pixel centres on integer coordinates; ours have them at +0.5.
_CV_OFFSET = 0.5
# A line that only the prediction carried over a frame is far less certain than a tracked one.
PREDICTED_QUALITY = 0.3
# A step on which too few points look like the drawn frame's (the limb is probably covered).
DOUBTFUL_QUALITY = 0.3
# A joint's winning estimate needs this many times the support of any estimate far from it.
JOINT_VOTE_MARGIN = 1.25


@dataclasses.dataclass(frozen=True)
class TrackSettings:
    """Tuning of the line tracker; the defaults suit limbs about 10 px wide or more in 360p-1080p video."""

    points_per_line: int = 9
    # Lucas-Kanade's window should lie mostly on the limb: one that takes in much background, or
    # a limb passing behind, follows that instead. On the demo's walker (limbs about 10 px wide,
    # legs and arms crossing) 11 px rather than 15 px took the p95 endpoint error from 5.1 to 3.7 px.
    window_px: int = 11
    pyramid_levels: int = 3
    # A point whose forward-backward error exceeds this is not trusted on that frame.
    max_fb_error_px: float = 0.5
    # Residuals of a good line fit are a fraction of a pixel; Tukey's weight rejects beyond c * scale.
    tukey_c: float = 4.685
    min_scale_px: float = 0.5
    # Fewer surviving points than this and the line counts as lost until its next drawn frame.
    min_points: int = 3
    # Forward and backward tracks that disagree by this much (mean endpoint distance) lose
    # about 40 % of their confidence.
    disagreement_px: float = 4.0
    snap_to_edges: bool = False
    snap_radius_px: float = 3.0
    # Appearance check: each point's patch, sampled in the line's own frame (so that the limb's
    # rotation and change of length do not matter), is compared with its patch on the drawn frame
    # the track started from; a point whose RMS difference exceeds max_patch_rms (in units of the
    # patches' contrast) has most likely slid onto whatever passes in front of the limb, and is
    # left out of the line fit; when too few points would be left, the line keeps its plain fit
    # but the step counts as doubtful (DOUBTFUL_QUALITY). 0 turns the check off.
    max_patch_rms: float = 1.0
    patch_half_px: float = 2.0
    # A track that arrives this far (mean endpoint distance) from the next drawn line of its line
    # loses about 40 % of its weight and confidence over the whole stretch it covered; 0: off.
    closure_px: float = 4.0
    # Shared joints (``LineTracker(joints=...)``): the estimates of one joint (every member line's
    # forward and backward track) within about 3 * joint_px of the best-supported one are averaged,
    # weighted by confidence and nearness to their drawn frames, and outvote the others; while
    # tracking, a line more than 2 * joint_px off its joint's consensus is put back on it.
    joint_px: float = 3.0


@dataclasses.dataclass
class TrackResult:
    """Lines over ``frames`` (F frames, L lines).

    frames: (F,) int scene frames.
    endpoints_px: (F, L, 2, 2) float, [start, end] x [x, y]; NaN where the line could not be
        tracked. On a line's drawn frames it is the drawn line, unchanged.
    confidence: (F, L) float in 0..1; 1 on drawn frames, 0 where untracked.
    drawn: (F, L) bool, the lines the user drew (never replaced by a tracked one).
    """

    frames: np.ndarray
    endpoints_px: np.ndarray
    confidence: np.ndarray
    drawn: np.ndarray

    def tracked_mask(self):
        """(F, L) bool: tracked (not drawn) lines with finite endpoints."""
        return ~self.drawn & np.isfinite(self.endpoints_px).all(axis=(2, 3))


class FrameSource:
    """Grayscale frames of a movie file or image sequence, addressed by scene frame.

    Blender's mapping from a scene frame to the 0-based frame of the file is
    ``scene_frame - frame_start + frame_offset`` (``MovieClip.frame_start``/``frame_offset``); an
    image sequence starts at the file the clip points to, as in Blender. Frames are decoded in
    blocks, in order, so that tracking backwards seeks once per block instead of once per frame;
    the last few blocks stay cached.
    """

    def __init__(self, filepath, *, is_sequence=False, frame_start=1, frame_offset=0, block_frames=24, cached_blocks=3):
        self.filepath = str(filepath)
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
            frames.append(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image)
        self._next_index = start + len(frames)
        return frames

    def close(self):
        self._capture.release()
        self._blocks.clear()


def line_params(settings):
    """(K,) fractions along a line where it is sampled; the ends are left out a little, as a
    drawn line's ends usually sit on joints where the background shows through the window."""
    return np.linspace(0.05, 0.95, settings.points_per_line)


def points_on_lines(endpoints_px, params):
    """(..., 2, 2) lines, (K,) fractions -> (..., K, 2) points."""
    start, end = endpoints_px[..., 0, None, :], endpoints_px[..., 1, None, :]
    t = params[:, None]
    return start + t * (end - start)


def snap_to_edges(gray, lines_px, params, settings):
    """Move each line onto the strongest image edge along its normal, within ``snap_radius_px``.

    gray: (H, W) uint8; lines_px: (M, 2, 2). Each sample point looks along the normal for the
    largest gradient across the line; points without a clear edge (no stronger than twice the
    profile's median) keep their place, and the line is refitted to the points. Lines that cannot
    be refitted are returned unchanged.
    """
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)
    points = points_on_lines(lines_px, params)  # (M, K, 2)
    direction = lines_px[:, 1] - lines_px[:, 0]
    length = np.linalg.norm(direction, axis=1, keepdims=True)
    normal = np.stack([-direction[:, 1], direction[:, 0]], axis=1) / np.maximum(length, 1e-9)
    step = 0.5
    offsets = np.arange(-settings.snap_radius_px, settings.snap_radius_px + step / 2, step)  # (S,)
    samples = points[:, :, None, :] + offsets[None, None, :, None] * normal[:, None, None, :]
    strength = np.abs(_sample(gx, samples) * normal[:, None, None, 0] + _sample(gy, samples) * normal[:, None, None, 1])
    best = np.clip(strength.argmax(axis=2), 1, len(offsets) - 2)
    left, centre, right = (np.take_along_axis(strength, (best + d)[..., None], axis=2)[..., 0] for d in (-1, 0, 1))
    curvature = left - 2.0 * centre + right
    # Sub-pixel peak of the parabola through the best sample and its neighbours.
    shift = np.where(curvature < 0, 0.5 * (left - right) / np.where(curvature < 0, curvature, -1.0), 0.0)
    offset = offsets[best] + np.clip(shift, -0.5, 0.5) * step
    clear = centre > 2.0 * np.median(strength, axis=2)
    snapped_points = points + np.where(clear, offset, 0.0)[..., None] * normal[:, None, :]
    snapped, _, _ = fit_lines(snapped_points, params, np.ones(clear.shape), settings)
    return np.where(np.isfinite(snapped).all(axis=(1, 2))[:, None, None], snapped, lines_px)


# cv2.remap's maps must be under 32767 wide: many samples go in rows of this many.
_REMAP_ROW = 4096


def _sample(image, xy_px):
    """Bilinear samples of a float32 image at (..., 2) points in our pixel convention."""
    flat = (xy_px.reshape(-1, 2) - _CV_OFFSET).astype(np.float32)
    n = len(flat)
    width = min(max(n, 1), _REMAP_ROW)
    grid = np.zeros((-(-max(n, 1) // width) * width, 2), np.float32)  # padded to whole rows
    grid[:n] = flat
    grid = grid.reshape(-1, width, 2)
    values = cv2.remap(image, grid[..., 0], grid[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return values.reshape(-1)[:n].reshape(xy_px.shape[:-1])


def fit_lines(points_px, params, weights, settings, iterations=3):
    """Robustly fit lines through points at known fractions along them.

    points_px: (L, K, 2); params: (K,); weights: (L, K) prior weights (0 = unusable point).
    Model: point_k = (1 - t_k) * start + t_k * end, fitted by iteratively reweighted least squares
    with Tukey's biweight, starting from the weights about the least-median line
    (``_least_median_start``). Returns endpoints (L, 2, 2) (NaN where too few points), the final
    weights (L, K) and the residuals (L, K) in pixels.
    """
    basis = np.stack([1.0 - params, params], axis=1)  # (K, 2)
    # Points with no weight may hold anything (a diverged flow search); keep them out of the sums.
    usable = np.isfinite(points_px).all(axis=2) & (weights > 0)
    pts = np.where(usable[..., None], points_px, 0.0)
    w = np.where(usable, weights, 0.0) * _least_median_start(pts, params, usable, settings)
    endpoints = np.full(points_px.shape[:1] + (2, 2), np.nan)
    residuals = np.full(w.shape, np.inf)
    for _ in range(iterations):
        normal = np.einsum("lk,ki,kj->lij", w, basis, basis)  # (L, 2, 2)
        rhs = np.einsum("lk,ki,lkd->lid", w, basis, pts)  # (L, 2, 2)
        solvable = ((w > 0).sum(axis=1) >= settings.min_points) & (np.linalg.det(normal) > 1e-9 * np.maximum(w.sum(axis=1), 1.0) ** 2)
        endpoints[:] = np.nan
        if not solvable.any():
            break
        endpoints[solvable] = np.linalg.solve(normal[solvable], rhs[solvable])
        model = np.einsum("ki,lid->lkd", basis, endpoints)
        residuals = np.linalg.norm(pts - model, axis=2)
        used = w > 0
        scale = _robust_scale(_masked_median(residuals, used), settings)
        # Unsolvable lines (NaN residuals) can have an infinite median; their weights are zeroed below anyway.
        scale = np.where(solvable, scale, settings.min_scale_px)
        w = np.where(used, weights * _biweight(residuals, scale, settings), 0.0)
        w[~solvable] = 0.0
    return endpoints, w, residuals


def _least_median_start(points_px, params, usable, settings):
    """(L, K) Tukey weights of the points about the line through the pair of points whose line
    has the least median residual (least median of squares over every pair).

    Reweighting from a plain least-squares fit cannot shed a few points that slid far along the
    line together (onto a limb sweeping along it, or a foot swinging past): they pull the first
    fit, and with it the scale, enough to stay in and drag the line. The best pair's line lies on
    the majority whenever more than half of the points are good. Lines with fewer than two
    usable points get weight 1 everywhere (the fit then finds them unsolvable anyway).
    """
    first, second = np.triu_indices(len(params), k=1)
    if len(first) == 0:
        return np.ones(usable.shape)
    t0, t1 = params[first], params[second]
    direction = (points_px[:, second] - points_px[:, first]) / (t1 - t0)[None, :, None]  # (L, P, 2)
    start = points_px[:, first] - t0[None, :, None] * direction
    model = start[:, :, None, :] + params[None, None, :, None] * direction[:, :, None, :]  # (L, P, K, 2)
    residuals = np.linalg.norm(model - points_px[:, None], axis=3)
    lines, pairs = residuals.shape[:2]
    in_sums = np.repeat(usable[:, None], pairs, axis=1).reshape(lines * pairs, -1)
    median = _masked_median(residuals.reshape(lines * pairs, -1), in_sums).reshape(lines, pairs)
    median = np.where(usable[:, first] & usable[:, second], median, np.inf)
    best = median.argmin(axis=1)
    rows = np.arange(lines)
    found = np.isfinite(median[rows, best])
    scale = _robust_scale(np.where(found, median[rows, best], 0.0), settings)
    return np.where(found[:, None], _biweight(residuals[rows, best], scale, settings), 1.0)


def _robust_scale(median_px, settings):
    """(L,) robust scales from median residuals: the normal-consistent MAD, floored at
    ``min_scale_px`` (NaN medians, of lines without points, at the floor too)."""
    return np.maximum(np.nan_to_num(median_px * 1.4826, nan=settings.min_scale_px), settings.min_scale_px)


def _biweight(residuals_px, scale_px, settings):
    """(L, K) Tukey's biweight of residuals at each line's scale (L,): 0 beyond tukey_c scales."""
    u = residuals_px / (settings.tukey_c * scale_px[:, None])
    return np.where(u < 1.0, (1.0 - u**2) ** 2, 0.0)


def _patch_rms(patches, reference, noise=5.0):
    """RMS difference of (M, K, S) patches from their references, relative to the patches'
    contrast (the RMS of both about their means, plus ``noise`` grey levels): (M, K). About 0.4
    for a point that stays on its texture, above 1 for one that has left it."""
    spread = 0.5 * (patches.var(axis=2) + reference.var(axis=2))
    return np.sqrt(((patches - reference) ** 2).mean(axis=2) / (spread + noise**2))


def _masked_median(values, mask):
    """Median of ``values`` (L, K) over ``mask`` per row; NaN for empty rows.

    Sorting with the masked-out entries pushed to the end is several times faster than
    ``np.nanmedian``, which goes through masked arrays.
    """
    ordered = np.sort(np.where(mask, values, np.inf), axis=1)
    count = mask.sum(axis=1)
    rows = np.arange(len(values))
    low = ordered[rows, np.maximum(count - 1, 0) // 2]
    high = ordered[rows, np.minimum(count // 2, values.shape[1] - 1)]
    return np.where(count > 0, 0.5 * (low + high), np.nan)


def similarity_motion(segments_from, segments_to, points):
    """Move points with the 2D similarity that takes each segment to its successor.

    segments_*: (L, 2, 2); points: (L, K, 2). Lines whose segments are not finite or degenerate
    keep their points where they are.
    """
    z = points[..., 0] + 1j * points[..., 1]
    a0, b0 = (segments_from[:, i, 0] + 1j * segments_from[:, i, 1] for i in (0, 1))
    a1, b1 = (segments_to[:, i, 0] + 1j * segments_to[:, i, 1] for i in (0, 1))
    with np.errstate(divide="ignore", invalid="ignore"):
        scale_rotation = (b1 - a1) / (b0 - a0)
    moved = scale_rotation[:, None] * (z - a0[:, None]) + a1[:, None]
    usable = np.isfinite(moved)
    z = np.where(usable, moved, z)
    return np.stack([z.real, z.imag], axis=-1)


def _as_prediction(prediction, frames, line_count):
    """Normalise a prediction (None, a (F, L, 2, 2) array or a callable frame -> (L, 2, 2)) to a
    callable returning an (L, 2, 2) array (NaN where nothing is predicted)."""
    if prediction is None:
        return None
    if callable(prediction):
        return lambda frame: _checked_prediction(prediction(frame), line_count)
    table = np.asarray(prediction, float)
    if table.shape != (len(frames), line_count, 2, 2):
        raise ValueError(f"prediction must have shape {(len(frames), line_count, 2, 2)}, got {table.shape}")
    first = frames[0]
    return lambda frame: table[frame - first]


def _checked_prediction(value, line_count):
    if value is None:
        return np.full((line_count, 2, 2), np.nan)
    value = np.asarray(value, float)
    if value.shape != (line_count, 2, 2):
        raise ValueError(f"a prediction must have shape {(line_count, 2, 2)}, got {value.shape}")
    return value


def _as_joint_groups(joints, line_count):
    """Normalise joint groups to a list of ((K,) lines, (K,) ends) int arrays, K >= 2.

    Groups that share an endpoint are one joint and are merged; endpoints in no group with
    another are left out."""
    if joints is None:
        return []
    parent = {}

    def root(node):
        while parent.setdefault(node, node) != node:
            parent[node] = parent[parent[node]]
            node = parent[node]
        return node

    for group in joints:
        members = [(int(line), int(end)) for line, end in group]
        for line, end in members:
            if not 0 <= line < line_count or end not in (0, 1):
                raise ValueError(f"a joint is a (line, end) pair with 0 <= line < {line_count} and end 0 or 1, got {(line, end)}")
            parent[root((line, end))] = root(members[0])
    merged = collections.defaultdict(list)
    for node in parent:
        merged[root(node)].append(node)
    groups = []
    for members in merged.values():
        if len(members) >= 2:
            members = np.array(sorted(members))
            groups.append((members[:, 0], members[:, 1]))
    return sorted(groups, key=lambda group: (group[0][0], group[1][0]))


def _joint_consensus(estimates, confidence, age, sigma):
    """The joint the most weight supports, from (N, M, 2) estimates (NaN: none) of N joints.

    Each estimate weighs its confidence over its age (frames since its drawn line, as in the
    blend); the estimate with the most weight within about ``sigma`` pixels of it wins and the
    estimates near it are averaged. Returns the joints (N, 2), their confidences (N,) (the
    agreeing estimates' mean confidence times their share of the weight) and found (N,) bool.
    """
    known = np.isfinite(estimates).all(axis=2)
    weight = np.where(known, confidence / np.maximum(age, 0.1), 0.0)
    estimates = np.nan_to_num(estimates)
    distance = np.linalg.norm(estimates[:, :, None] - estimates[:, None], axis=3)  # (N, M, M)
    kernel = np.where(distance < 3.0 * sigma, np.exp(-0.5 * (distance / sigma) ** 2), 0.0)
    support = np.where(known, (kernel * weight[:, None, :]).sum(axis=2), -1.0)
    best = support.argmax(axis=1)
    agreeing = weight * kernel[np.arange(len(estimates)), best]
    # A vote between far-apart estimates must be clear: when an estimate outside the winner's
    # neighbourhood has nearly its support, the joint is undecided (each line keeps its own
    # track) rather than settled by which line happens to come first.
    rival = np.where(known & (kernel[np.arange(len(estimates)), best] == 0.0), support, 0.0).max(axis=1, initial=0.0)
    decided = support.max(axis=1, initial=0.0) >= JOINT_VOTE_MARGIN * rival
    agreeing = np.where(decided[:, None], agreeing, 0.0)
    total = agreeing.sum(axis=1)
    found = total > 0
    safe = np.where(found, total, 1.0)
    joint = (agreeing[..., None] * estimates).sum(axis=1) / safe[:, None]
    joint_confidence = (agreeing * confidence).sum(axis=1) / safe * total / np.where(found, weight.sum(axis=1), 1.0)
    return joint, joint_confidence, found


class LineTracker:
    """Track L lines through scene frames ``first..last`` from the lines drawn on some of them.

    drawn_px: (F, L, 2, 2) float over frames first..last, NaN where line l is not drawn on frame f.
    prediction: optional, where each line's bone is expected on each frame (for example the solved
        pose of the previous frames, projected), as a (F, L, 2, 2) array or a callable
        ``frame -> (L, 2, 2)``; NaN where unknown. Only its motion from frame to frame is used:
        it starts each point's optical-flow search and carries a lost line along (with low
        confidence), so it need not coincide with the drawn line.

    joints: optional groups of line endpoints that are one image point, such as a bone's tail and
        its connected child's head: a sequence of groups, each a sequence of (line, end) pairs with
        end 0 (start) or 1 (end). While tracking, a line whose endpoint strays more than
        ``2 * joint_px`` from its group's consensus has failed: it is put on the consensus and its
        points start afresh there; when the tracks are blended, each group's endpoints are set to
        the estimate the most weight supports (averaged with those near it). None: every line is
        tracked on its own.

    ``steps()`` is a generator yielding ``(done, total)`` so a modal operator can interleave the
    work with the user interface; ``run()`` does it all at once. The result is in ``self.result``.
    """

    def __init__(self, source, first, last, drawn_px, *, prediction=None, joints=None, settings=TrackSettings()):
        self.source = source
        self.frames = np.arange(first, last + 1)
        self.drawn_px = np.asarray(drawn_px, float)
        if self.drawn_px.ndim != 4 or self.drawn_px.shape[0] != len(self.frames) or self.drawn_px.shape[2:] != (2, 2):
            raise ValueError(f"drawn_px must have shape ({len(self.frames)}, L, 2, 2), got {self.drawn_px.shape}")
        self.settings = settings
        self.params = line_params(settings)
        self.predict = _as_prediction(prediction, self.frames, self.drawn_px.shape[1])
        self.joints = _as_joint_groups(joints, self.drawn_px.shape[1])
        self.result = None
        grid = np.arange(-settings.patch_half_px, settings.patch_half_px + 0.5, 1.0)
        self._patch_offsets = np.stack(np.meshgrid(grid, grid, indexing="ij"), axis=-1).reshape(-1, 2)
        self._lk = dict(
            winSize=(settings.window_px, settings.window_px),
            maxLevel=settings.pyramid_levels,
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 0.03),
        )

    def run(self):
        for _ in self.steps():
            pass
        return self.result

    def steps(self):
        total = 2 * len(self.frames)
        forward = yield from self._sweep(+1, 0, total)
        backward = yield from self._sweep(-1, len(self.frames), total)
        self.result = self._blend(forward, backward)
        yield total, total

    def _sweep(self, direction, done, total):
        """Propagate every line from its drawn frames in one direction.

        Returns endpoints (F, L, 2, 2), confidence (F, L) and frames since the drawn line (F, L).
        """
        count, lines = len(self.frames), self.drawn_px.shape[1]
        out = np.full((count, lines, 2, 2), np.nan)
        confidence = np.zeros((count, lines))
        age = np.zeros((count, lines))
        points = np.full((lines, len(self.params), 2), np.nan)
        current = np.full((lines, 2, 2), np.nan)
        current_confidence = np.zeros(lines)
        current_age = np.zeros(lines)
        reference = np.full((lines, len(self.params), len(self._patch_offsets)), np.nan, np.float32)
        # How far each track ended from the next drawn line of its line, over the frames it covered.
        closure = np.full((count, lines), np.nan)
        started = np.full(lines, -1)
        order = range(count) if direction > 0 else range(count - 1, -1, -1)
        previous = None
        for step, i in enumerate(order):
            image = self.source.gray(int(self.frames[i]))
            active = np.isfinite(current).all(axis=(1, 2))
            if previous is not None and active.any():
                frame0, frame1 = int(self.frames[i - direction]), int(self.frames[i])
                points[active], current[active], quality = self._advance(previous, image, frame0, frame1, active, points[active], current[active], reference[active])
                current_confidence[active] *= quality
                current_age[active] += 1
            drawn = np.isfinite(self.drawn_px[i]).all(axis=(1, 2))
            for line in np.nonzero(drawn & (started >= 0))[0]:
                span = slice(min(started[line], i), max(started[line], i) + 1)
                if np.isfinite(current[line]).all():
                    closure[span, line] = np.linalg.norm(current[line] - self.drawn_px[i, line], axis=1).mean()
            started[drawn] = i
            current[drawn] = self.drawn_px[i, drawn]
            points[drawn] = points_on_lines(current[drawn], self.params)
            if self.settings.max_patch_rms > 0 and drawn.any():
                reference[drawn] = self._patches(image, points[drawn], current[drawn])
            current_confidence[drawn], current_age[drawn] = 1.0, 0.0
            if self.joints:
                self._join_tracks(current, points, current_confidence, current_age, drawn, image, reference)
            out[i], confidence[i], age[i] = current, current_confidence, current_age
            previous = image
            yield done + step + 1, total
        if self.settings.closure_px > 0:
            # Floored: a contradicted track is barely trusted, but still better than no line at all.
            factor = np.maximum(np.exp(-0.5 * (np.nan_to_num(closure, nan=0.0) / self.settings.closure_px) ** 2), 1e-3)
            confidence = confidence * np.where(age > 0, factor, 1.0)
        return out, confidence, age

    def _join_tracks(self, current, points, confidence, age, drawn, image, reference):
        """In place: a tracked line whose endpoint is more than ``2 * joint_px`` from its joint's
        consensus (on this frame, weighted by the tracks' running confidence and age; lines drawn
        on this frame are the strongest) has lost its joint: it is put on the consensus and its
        points start afresh along it. Lines within that distance are left to the flow."""
        shift = np.zeros(current.shape)
        for lines, tips in self.joints:
            # Each track's vote also weighs how much the image at its end of the line still looks
            # like the drawn frame there: of two equally sure tracks the one dragged off by
            # something passing in front loses.
            looks = self._end_looks(image, current, reference, lines, tips)
            joint, _, found = _joint_consensus(current[None, lines, tips], (confidence[lines] * looks)[None], age[None, lines], self.settings.joint_px)
            if not found[0]:
                continue
            for line, tip in zip(lines, tips):
                if not drawn[line] and np.isfinite(current[line]).all():
                    step = joint[0] - current[line, tip]
                    if np.linalg.norm(step) > 2.0 * self.settings.joint_px:
                        shift[line, tip] = step
        moved = np.nonzero(np.abs(shift).sum(axis=(1, 2)) > 0)[0]
        if moved.size:
            current[moved] += shift[moved]
            points[moved] = points_on_lines(current[moved], self.params)

    def _end_looks(self, image, current, reference, lines, tips):
        """(K,) factors in (0, 1]: how well the point nearest each member line's ``tip`` end
        matches its patch on the line's drawn frame (1 when unknown or the check is off)."""
        looks = np.ones(len(lines))
        if self.settings.max_patch_rms <= 0:
            return looks
        index = np.where(tips == 0, 0, len(self.params) - 1)
        ok = np.isfinite(current[lines]).all(axis=(1, 2)) & np.isfinite(reference[lines, index]).all(axis=1)
        if ok.any():
            at = points_on_lines(current[lines[ok]], self.params)[np.arange(ok.sum()), index[ok]][:, None]
            rms = _patch_rms(self._patches(image, at, current[lines[ok]]), reference[lines[ok], index[ok]][:, None])[:, 0]
            looks[ok] = np.exp(-0.5 * (rms / self.settings.max_patch_rms) ** 2)
        return looks

    def _patches(self, image, points, lines):
        """(M, K, S) float32 patches round the (M, K, 2) points, in the frame of their (M, 2, 2) lines."""
        direction = lines[:, 1] - lines[:, 0]
        direction = direction / np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-9)
        normal = np.stack([-direction[:, 1], direction[:, 0]], axis=1)
        along, across = self._patch_offsets[:, 0], self._patch_offsets[:, 1]
        xy = points[:, :, None, :] + along[None, None, :, None] * direction[:, None, None, :] + across[None, None, :, None] * normal[:, None, None, :]
        return _sample(image.astype(np.float32) if image.dtype != np.float32 else image, np.nan_to_num(xy, nan=-1e4))

    def _advance(self, image0, image1, frame0, frame1, active, points, lines, reference=None):
        """Move the points of the M active lines from one frame to the next.

        active: (L,) bool; points: (M, K, 2); lines: (M, 2, 2). Returns the new points, the new
        lines (NaN where lost) and each line's quality on this step (the fraction of its points
        that survived; 0 when lost, ``PREDICTED_QUALITY`` when only the prediction carried it).
        """
        settings = self.settings
        m, k = points.shape[:2]
        guess, motion = points, None
        if self.predict is not None:
            motion = self.predict(frame0)[active], self.predict(frame1)[active]
            guess = similarity_motion(*motion, points)
        moved, ok = self._flow(image0, image1, points.reshape(-1, 2), guess.reshape(-1, 2))
        moved, ok = moved.reshape(m, k, 2), ok.reshape(m, k)
        fitted, weights, _ = fit_lines(moved, self.params, ok.astype(float), settings)
        found = np.isfinite(fitted).all(axis=(1, 2))
        doubtful = np.zeros(m, bool)
        if settings.max_patch_rms > 0 and found.any():
            rms = _patch_rms(self._patches(image1, moved[found], fitted[found]), reference[found])
            looks = ok.copy()
            looks[found] &= rms <= settings.max_patch_rms
            checked, checked_weights, _ = fit_lines(moved, self.params, looks.astype(float), settings)
            kept = np.isfinite(checked).all(axis=(1, 2))
            fitted[kept], weights[kept] = checked[kept], checked_weights[kept]
            doubtful = found & ~kept
        if settings.snap_to_edges and found.any():
            fitted[found] = snap_to_edges(image1, fitted[found], self.params, settings)
        # Inliers stay on the texture they follow; the others restart where the fitted line says.
        new_points = np.where((weights > 0)[..., None], moved, points_on_lines(fitted, self.params))
        quality = np.where(found, (weights > 0).sum(axis=1) / k, 0.0)
        quality[doubtful] *= DOUBTFUL_QUALITY
        if motion is not None:
            carried = ~found & np.isfinite(motion[0]).all(axis=(1, 2)) & np.isfinite(motion[1]).all(axis=(1, 2))
            fitted[carried] = similarity_motion(motion[0][carried], motion[1][carried], lines[carried])
            new_points[carried] = points_on_lines(fitted[carried], self.params)
            quality[carried] = PREDICTED_QUALITY
        return new_points, fitted, quality

    def _blend(self, forward, backward):
        """Join the forward and backward sweeps into a TrackResult.

        Between two drawn frames each track is weighted by its confidence and by how near its
        drawn frame is (linear in time when the confidences are equal); tracks that disagree
        lose confidence. Drawn lines are copied unchanged.
        """
        (ends_f, conf_f, age_f), (ends_b, conf_b, age_b) = forward, backward
        has_f = np.isfinite(ends_f).all(axis=(2, 3))
        has_b = np.isfinite(ends_b).all(axis=(2, 3))
        w_f = np.where(has_f, conf_f * np.where(has_b, age_b, 1.0), 0.0)
        w_b = np.where(has_b, conf_b * np.where(has_f, age_f, 1.0), 0.0)
        total = w_f + w_b
        usable = total > 0
        safe = np.where(usable, total, 1.0)
        ends = (w_f[..., None, None] * np.nan_to_num(ends_f) + w_b[..., None, None] * np.nan_to_num(ends_b)) / safe[..., None, None]
        confidence = (w_f * conf_f + w_b * conf_b) / safe
        # The blend is off by up to the weaker track's share of the disagreement when the
        # stronger track is right: near a drawn frame a far-travelled track hardly matters.
        disagreement = np.linalg.norm(np.nan_to_num(ends_f - ends_b), axis=3).mean(axis=2)
        share = 2.0 * np.minimum(w_f, w_b) / safe
        confidence *= np.exp(-0.5 * (share * disagreement / self.settings.disagreement_px) ** 2)
        ends[~usable] = np.nan
        confidence[~usable] = 0.0
        if self.joints:
            ends, confidence = self._share_joints(forward, backward, ends, confidence)
        drawn = np.isfinite(self.drawn_px).all(axis=(2, 3))
        ends[drawn] = self.drawn_px[drawn]
        confidence[drawn] = 1.0
        return TrackResult(self.frames, ends, confidence, drawn)

    def _share_joints(self, forward, backward, ends, confidence):
        """Put every joint group's endpoints on the estimate of the joint the most weight supports.

        Each member line's forward and backward track is one estimate of the joint, weighted as
        in the blend (its confidence over its frames since the drawn line); see
        ``_joint_consensus``. Only lines the blend kept are changed: a line's confidence becomes
        the geometric mean of its two endpoints' (a joint's is the agreeing estimates' confidence
        times their share of the weight, a free endpoint's the line's own), so a line put back on
        a sure joint is still doubted when its other end is.
        """
        (ends_f, conf_f, age_f), (ends_b, conf_b, age_b) = forward, backward
        kept = np.isfinite(ends).all(axis=(2, 3))
        ends = ends.copy()
        end_confidence = np.repeat(confidence[..., None], 2, axis=2)
        for lines, tips in self.joints:
            estimates = np.concatenate([ends_f[:, lines, tips], ends_b[:, lines, tips]], axis=1)  # (F, 2K, 2)
            conf = np.concatenate([conf_f[:, lines], conf_b[:, lines]], axis=1)
            age = np.concatenate([age_f[:, lines], age_b[:, lines]], axis=1)
            joint, joint_confidence, found = _joint_consensus(estimates, conf, age, self.settings.joint_px)
            for line, tip in zip(lines, tips):
                change = found & kept[:, line]
                ends[change, line, tip] = joint[change]
                end_confidence[change, line, tip] = joint_confidence[change]
        return ends, np.where(kept, np.sqrt(end_confidence.prod(axis=2)), confidence)

    def _flow(self, image0, image1, points, guess):
        """LK from image0 to image1 starting at ``guess``, and back; returns (N, 2) points and
        (N,) bool trusted (found both ways, back within ``max_fb_error_px`` of the start, inside)."""
        p0 = (points - _CV_OFFSET).astype(np.float32).reshape(-1, 1, 2)
        p1 = (guess - _CV_OFFSET).astype(np.float32).reshape(-1, 1, 2)
        finite = np.isfinite(p0).all(axis=2).ravel() & np.isfinite(p1).all(axis=2).ravel()
        p0[~finite], p1[~finite] = 0.0, 0.0
        expected_motion = p1 - p0
        p1, status, _ = cv2.calcOpticalFlowPyrLK(image0, image1, p0, p1, flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **self._lk)
        # The way back starts from the predicted motion undone (without a prediction: where the
        # point arrived), so a jump that only the prediction could follow can still pass the check.
        back, status_back, _ = cv2.calcOpticalFlowPyrLK(image1, image0, p1, p1 - expected_motion, flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **self._lk)
        fb_error = np.linalg.norm(back - p0, axis=2).ravel()
        height, width = image1.shape
        inside = (p1[:, 0, 0] >= 0) & (p1[:, 0, 0] <= width - 1) & (p1[:, 0, 1] >= 0) & (p1[:, 0, 1] <= height - 1)
        ok = finite & (status.ravel() == 1) & (status_back.ravel() == 1) & (fb_error < self.settings.max_fb_error_px) & inside
        return p1.reshape(-1, 2).astype(float) + _CV_OFFSET, ok
