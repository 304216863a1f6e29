"""Pure NumPy pose solver (never imports bpy, mathutils or cv2)."""
from .geometry import Camera, Pose

__all__ = ["Camera", "Pose"]
