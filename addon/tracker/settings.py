"""The line tracker's tuning."""
import dataclasses


@dataclasses.dataclass(frozen=True)
class TrackSettings:
    """Tuning of the line tracker; the defaults suit limbs about 10 px wide or more in 360p-1080p video."""

    points_per_line: int = 9
    # Lucas-Kanade's window should lie mostly on the limb: one that takes in much background, or
    # a limb passing behind, follows that instead (docs/decisions/addon.md).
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
