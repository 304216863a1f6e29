"""The list of the feature lines on the current frame (Feature Lines panel): each line's bone, where
it came from, its residual, and a check box that uses it in the solve or leaves it out
(``vas.enable_feature_line``, so a tracked line the user decides on becomes the user's)."""
import bpy
import numpy as np

from . import feature_store


def line_text(item) -> str:
    """A row's text after the bone: where the line came from (with the tracker's confidence) and
    its residual in the last solve of its frame."""
    confidence = feature_store.confidence(item)
    text = item.bl_rna.properties["source"].enum_items[item.source].name
    if confidence is not None:
        text += f" {confidence:.2f}"
    residual = feature_store.residual(item)
    return text if residual is None else f"{text}, {residual:.1f} px"


class VAS_UL_feature_lines(bpy.types.UIList):
    """The armature's feature lines on the current frame"""

    def filter_items(self, context, data, propname):
        features = getattr(data, propname)
        frames = np.empty(len(features), dtype=np.int32)
        features.foreach_get("frame", frames)  # in bulk: a tracked armature holds thousands
        on_frame = frames == context.scene.frame_current
        if self.filter_name:
            named = bpy.types.UI_UL_list.filter_items_by_name(self.filter_name, self.bitflag_filter_item, features, "bone")
            on_frame &= np.array(named, dtype=bool) if named else True
        return [self.bitflag_filter_item if shown else 0 for shown in on_frame], []

    def draw_item(self, _context, layout, _data, item, _icon, _active_data, _active_propname, index=0):
        row = layout.row(align=True)
        op = row.operator("vas.enable_feature_line", text="", emboss=False,
                          icon='CHECKBOX_HLT' if item.enabled else 'CHECKBOX_DEHLT')
        op.index, op.enable = index, not item.enabled
        row.label(text=item.bone, icon='BONE_DATA')
        row.label(text=line_text(item))


def draw(layout, armature, frame):
    """The list of the armature's lines on ``frame``, under a heading."""
    layout.label(text=f"Lines on frame {frame}")
    layout.template_list("VAS_UL_feature_lines", "", armature.vas, "features", armature.vas, "active_feature_index", rows=3)


classes = (VAS_UL_feature_lines,)
