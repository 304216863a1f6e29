"""The zip Blender's tool builds installs, enables, disables cleanly and enables again."""
import addon_utils
import bpy


def _registered_names():
    """Everything of ours Blender knows about: RNA types, operators, the Object property."""
    types = {name for name in dir(bpy.types) if name.startswith(("VAS_", "CLIP_PT_vas_", "VIEW3D_PT_vas_"))}
    operators = {name for name in dir(bpy.ops.vas)}
    # Registered property groups are not listed in bpy.types; their classes know.
    groups = {cls.__name__ for cls in bpy.types.PropertyGroup.__subclasses__() if cls.__name__.startswith("VAS_") and cls.is_registered}
    prop = {"Object.vas"} if hasattr(bpy.types.Object, "vas") else set()
    return types | operators | groups | prop


def test_enabled_as_user_extension(installed_extension):
    assert installed_extension == "bl_ext.user_default.video_animation_studio"
    assert addon_utils.check(installed_extension) == (True, True)
    module = __import__(installed_extension, fromlist=["addon"])
    assert module.__file__.startswith(bpy.utils.user_resource("EXTENSIONS")), module.__file__


def test_operators_and_panels_registered(installed_extension):
    assert bpy.ops.vas.load_video.idname() == "VAS_OT_load_video"
    assert bpy.ops.vas.load_video.idname_py() == "vas.load_video"
    for panel in ("CLIP_PT_vas_video", "VIEW3D_PT_vas_video"):
        cls = getattr(bpy.types, panel)
        assert cls.bl_category == "Video & Animation"
        assert cls.bl_region_type == "UI"
    assert hasattr(bpy.types.Object, "vas")


def test_disable_leaves_nothing_and_enable_restores(installed_extension):
    before = _registered_names()
    assert "load_video" in before and "VAS_PG_actor" in before

    errors = []
    addon_utils.disable(installed_extension, default_set=True, handle_error=errors.append)
    assert errors == []
    assert addon_utils.check(installed_extension) == (False, False)
    assert _registered_names() == set(), "still registered after disabling"

    addon_utils.enable(installed_extension, default_set=True, handle_error=errors.append)
    assert errors == []
    assert addon_utils.check(installed_extension) == (True, True)
    assert _registered_names() == before
