"""The line tracker: every line's forward and backward track from its drawn frames, blended into
one ``TrackResult``."""
import dataclasses

import cv2
import numpy as np

from .frames import CV_OFFSET, sample
from .joints import as_joint_groups, joint_consensus
from .lines import fit_lines, line_params, points_on_lines, snap_to_edges
from .motion import as_prediction, similarity_motion
from .settings import TrackSettings

# A line that only the prediction carried over a frame is far less certain than a tracked one.
PREDICTED_QUALITY = 0.3
# A step on which too few points look like the drawn frame's (the limb is probably covered).
DOUBTFUL_QUALITY = 0.3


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


def _patch_rms(patches, reference, noise=5.0):
    """RMS difference of (M, K, S) patches from their references, relative to the patches'
    contrast (the RMS of both about their means, plus ``noise`` grey levels): (M, K). About 0.4
    for a point that stays on its texture, above 1 for one that has left it."""
    spread = 0.5 * (patches.var(axis=2) + reference.var(axis=2))
    return np.sqrt(((patches - reference) ** 2).mean(axis=2) / (spread + noise**2))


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
        self.predict = as_prediction(prediction, self.frames, self.drawn_px.shape[1])
        self.joints = as_joint_groups(joints, self.drawn_px.shape[1])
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
            joint, _, found = joint_consensus(current[None, lines, tips], (confidence[lines] * looks)[None], age[None, lines], self.settings.joint_px)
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
        return sample(image.astype(np.float32) if image.dtype != np.float32 else image, np.nan_to_num(xy, nan=-1e4))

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
        ``joint_consensus``. Only lines the blend kept are changed: a line's confidence becomes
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
            joint, joint_confidence, found = joint_consensus(estimates, conf, age, self.settings.joint_px)
            for line, tip in zip(lines, tips):
                change = found & kept[:, line]
                ends[change, line, tip] = joint[change]
                end_confidence[change, line, tip] = joint_confidence[change]
        return ends, np.where(kept, np.sqrt(end_confidence.prod(axis=2)), confidence)

    def _flow(self, image0, image1, points, guess):
        """LK from image0 to image1 starting at ``guess``, and back; returns (N, 2) points and
        (N,) bool trusted (found both ways, back within ``max_fb_error_px`` of the start, inside)."""
        p0 = (points - CV_OFFSET).astype(np.float32).reshape(-1, 1, 2)
        p1 = (guess - CV_OFFSET).astype(np.float32).reshape(-1, 1, 2)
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
        return p1.reshape(-1, 2).astype(float) + CV_OFFSET, ok
