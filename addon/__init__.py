"""The Blender layer: everything that touches bpy."""
