"""Pure NumPy pose solver (never imports bpy, mathutils or cv2)."""
from .geometry import Camera, Pose
from .rigid import BatchFitResult, FitResult, PosePrior, feature_residuals, fit_pose, fit_pose_batch

__all__ = ["Camera", "Pose", "PosePrior", "FitResult", "BatchFitResult", "fit_pose", "fit_pose_batch", "feature_residuals"]
