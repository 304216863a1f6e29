"""The solver must work without Blender: its tests run with bpy and mathutils unimportable."""
import sys

_BLOCKED = ("bpy", "mathutils")


class _BlockBlender:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in _BLOCKED:
            raise ImportError(f"{name} is blocked in the solver tests: solver/ must not need Blender")
        return None


sys.meta_path.insert(0, _BlockBlender())
