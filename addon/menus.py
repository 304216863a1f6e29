"""Every operator in a menu, so F3 (menu search) finds it: a "Video Animation" submenu in the Clip
Editor's Clip menu and in the 3D View's Object and Pose menus (the Sample Walker is in Add >
Armature, ``ops_sample_rig``).

A menu's entries are data (``CLIP_ENTRIES``, ``VIEW3D_ENTRIES``) so a test can check that every
registered operator is listed; the draw functions only lay them out.
"""
import bpy

LABEL = "Video Animation"


def _current_frame(op, context):
    op.frame_start = op.frame_end = context.scene.frame_current


def _scene_range(op, context):
    op.frame_start, op.frame_end = context.scene.frame_start, context.scene.frame_end


def _direction(direction):
    def set_direction(op, _context):
        op.direction = direction

    return set_direction


def _tail(nearer):
    def set_tail(op, _context):
        op.tail_nearer = nearer

    return set_tail


def _draw_mode(mode):
    def set_mode(op, _context):
        op.mode = mode

    return set_mode


# (operator, text (None: its label), icon, sets its properties or None); None draws a separator.
# Not listed: the buttons of one line's row in the line and doubted lists, and of one decision's row
# in the Depth Review, and of one view's row in the Video panel (``ROW_OPERATORS``), which act on that row.
_VIDEO = (("vas.load_video", None, 'FILE_MOVIE', None),)
_FILES = (("vas.import_features", None, 'IMPORT', None), ("vas.import_keypoints", None, 'IMPORT', None),
          ("vas.export_features", None, 'EXPORT', None))
_TRACK = (("vas.track_features", None, 'TRACKER', None),)
_SOLVE = (
    ("vas.solve", "Solve Frame", 'POSE_HLT', _current_frame),
    ("vas.solve", "Solve Scene Range", 'ARMATURE_DATA', _scene_range),
    ("vas.flip_bone", None, 'ARROW_LEFTRIGHT', None),
    ("vas.clear_solve", None, 'X', None),
    ("vas.jump_to_depth_decision", "Next Depth Decision", 'TRIA_RIGHT', _direction('NEXT')),
    ("vas.jump_to_depth_decision", "Previous Depth Decision", 'TRIA_LEFT', _direction('PREVIOUS')),
    ("vas.set_depth_hint", "Tail Nearer", 'TRIA_DOWN', _tail(True)),
    ("vas.set_depth_hint", "Tail Farther", 'TRIA_UP', _tail(False)),
    ("vas.remove_depth_hint", None, 'REMOVE', None),
    ("vas.clear_depth_hints", None, 'TRASH', None),
)
CLIP_ENTRIES = (
    *_VIDEO, None,
    ("vas.draw_feature_line", None, 'GREASEPENCIL', None),
    ("vas.draw_feature_line", "Click Joints", 'BONE_DATA', _draw_mode('CLICK')),
    ("vas.features_from_tracks", None, 'TRACKER', None),
    ("vas.features_from_annotations", None, 'STROKE', None),
    *_FILES, None,
    *_TRACK,
    ("vas.jump_to_doubted_line", "Next Doubted Line", 'TRIA_RIGHT', _direction('NEXT')),
    ("vas.jump_to_doubted_line", "Previous Doubted Line", 'TRIA_LEFT', _direction('PREVIOUS')),
    None,
    *_SOLVE,
)
ROW_OPERATORS = ("vas.enable_feature_line", "vas.go_to_feature_line", "vas.go_to_depth_decision", "vas.settle_depth_decision",
                 "vas.show_view", "vas.remove_view")
_RETARGET = (("vas.retarget", None, 'ARMATURE_DATA', None),)
VIEW3D_ENTRIES = (*_VIDEO, None, *_FILES, None, *_TRACK, None, *_SOLVE, None, *_RETARGET)


def _draw_entries(layout, context, entries):
    for entry in entries:
        if entry is None:
            layout.separator()
            continue
        idname, text, icon, set_properties = entry
        op = layout.operator(idname, icon=icon) if text is None else layout.operator(idname, text=text, icon=icon)
        if set_properties is not None:
            set_properties(op, context)


class VAS_MT_clip(bpy.types.Menu):
    bl_label = LABEL
    bl_idname = "VAS_MT_clip"

    def draw(self, context):
        _draw_entries(self.layout, context, CLIP_ENTRIES)


class VAS_MT_view3d(bpy.types.Menu):
    bl_label = LABEL
    bl_idname = "VAS_MT_view3d"

    def draw(self, context):
        _draw_entries(self.layout, context, VIEW3D_ENTRIES)


def _submenu(menu):
    def draw(self, _context):
        self.layout.separator()
        self.layout.menu(menu.bl_idname, icon='SEQUENCE')

    return draw


# Host menu -> the submenu appended to it.
HOSTS = {"CLIP_MT_clip": VAS_MT_clip, "VIEW3D_MT_object": VAS_MT_view3d, "VIEW3D_MT_pose": VAS_MT_view3d}
APPENDED = {host: _submenu(menu) for host, menu in HOSTS.items()}
classes = (VAS_MT_clip, VAS_MT_view3d)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    for host, draw in APPENDED.items():
        getattr(bpy.types, host).append(draw)


def unregister():
    for host, draw in APPENDED.items():
        getattr(bpy.types, host).remove(draw)
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
