"""Pure NumPy pose solver (never imports bpy, mathutils or cv2).

Modules, each one concept: ``geometry`` (cameras, poses, rotations, projection), ``rigid`` (one
part's fit), ``lsq`` (least squares), ``skeleton`` (the armature's kinematics), ``features``,
``settings``, ``frame`` (what a frame is), ``objective`` (its terms and minimiser), ``per_bone``
(the paper's mode), ``flips`` and ``flip_search`` (depth mirrors), ``strategy`` (how a frame is
solved), ``result``, ``sequence`` and ``smoothing`` (frames in time).
"""
from .geometry import Camera, Pose
from .rigid import BatchFitResult, FitResult, PosePrior, feature_residuals, fit_pose, fit_pose_batch

__all__ = ["Camera", "Pose", "PosePrior", "FitResult", "BatchFitResult", "fit_pose", "fit_pose_batch", "feature_residuals"]
from .skeleton import Skeleton, SkeletonPose, matrix_from_quaternion, quaternion_from_matrix
from .features import FEATURE_KINDS, Feature, FeatureSet
from .settings import MODES, GroundContact, SolveSettings
from .result import BONE_STATUSES, FRAME_STATUSES, FrameResult
from .strategy import flip_bone, solve_frame
from .sequence import RESTARTS, SequenceResult, continuous_quaternions, jitter_mm, solve_sequence

__all__ += ["Skeleton", "SkeletonPose", "quaternion_from_matrix", "matrix_from_quaternion", "RESTARTS", "continuous_quaternions",
            "MODES", "FEATURE_KINDS", "BONE_STATUSES", "FRAME_STATUSES", "Feature", "FeatureSet", "FrameResult", "GroundContact",
            "SolveSettings", "solve_frame", "flip_bone", "SequenceResult", "solve_sequence", "jitter_mm"]
