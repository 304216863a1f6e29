"""The list of the feature lines on the current frame (Feature Lines panel): each line's bone, where
it came from, its residual, and a check box that uses it in the solve or leaves it out
(``vas.enable_feature_line``, so a tracked line the user decides on becomes the user's)."""
import bpy
import numpy as np

from . import feature_store
from .properties import context_view


def line_text(item) -> str:
    """A row's text after the bone: where the line came from (with the tracker's confidence) and
    its residual in the last solve of its frame."""
    confidence = feature_store.confidence(item)
    text = item.bl_rna.properties["source"].enum_items[item.source].name
    if confidence is not None:
        text += f" {confidence:.2f}"
    residual = feature_store.residual(item)
    return text if residual is None else f"{text}, {residual:.1f} px"


def rows_shown(features, frame, view):
    """(N,) bool: the features on ``frame`` in ``view`` (an index of ``properties.actor_views``;
    None, a clip that is no view of the armature: none)."""
    frames, views = np.empty(len(features), dtype=np.int32), np.empty(len(features), dtype=np.int32)
    features.foreach_get("frame", frames)  # in bulk: a tracked armature holds thousands
    features.foreach_get("view", views)
    return (frames == frame) & (views == (-1 if view is None else view))


class VAS_UL_feature_lines(bpy.types.UIList):
    """The armature's feature lines on the current frame in the view shown (``properties.context_view``)"""

    def filter_items(self, context, data, propname):
        features = getattr(data, propname)
        view = context_view(context, data.id_data)
        on_frame = rows_shown(features, context.scene.frame_current, None if view is None else view.index)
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
