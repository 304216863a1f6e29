"""The error boundaries: a user's mistake is one sentence; a bug is one sentence too, naming the
log file its traceback went to (no traceback on the terminal or in the report)."""
import os
import subprocess
import sys

import pytest

from scene_helpers import installed


def test_a_bug_in_an_operator_is_reported_in_one_line_with_its_log(blender, tmp_path):
    bpy = blender
    errors = installed("errors")

    class VAS_OT_test_fails(bpy.types.Operator):
        bl_idname = "vas.test_fails"
        bl_label = "Fails"

        @errors.reports_user_errors
        def execute(self, context):
            return {"done": {"FINISHED"}}["x" * 1000]  # a KeyError carrying a long message

    bpy.utils.register_class(VAS_OT_test_fails)
    try:
        with pytest.raises(RuntimeError) as failed:
            bpy.ops.vas.test_fails()
    finally:
        bpy.utils.unregister_class(VAS_OT_test_fails)
    message = str(failed.value)
    assert "internal error in vas.test_fails (KeyError: " in message and "Traceback" not in message, message
    assert len(message) < 700, "the bug's message is quoted, not copied whole"
    log = message.split("the traceback is in ")[1].split(". Please report")[0]
    with open(log, encoding="utf-8") as f:
        text = f.read()
    assert text.startswith("Traceback") and "KeyError" in text
    # The log folder must not shadow the package: 'python -m video_animation_studio' run in the
    # temporary directory imported a folder named like it instead (a helper's review found it).
    shadow = tmp_path / os.path.basename(os.path.dirname(log))
    shadow.mkdir()
    run = subprocess.run([sys.executable, "-c", "import video_animation_studio as v; print(v.__file__)"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and run.stdout.strip().endswith("__init__.py"), (run.stdout, run.stderr[-500:])


def test_render_of_a_scene_without_a_camera_says_so_in_one_line(blender, tmp_path):
    bpy = blender
    for camera in [o for o in bpy.data.objects if o.type == 'CAMERA']:
        bpy.data.objects.remove(camera)
    path = tmp_path / "no_camera.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    run = subprocess.run([sys.executable, "-m", "video_animation_studio", "render", str(path), "--frames", "1-2",
                          "--output", str(tmp_path / "out.mp4")], capture_output=True, text=True, timeout=120)
    assert run.returncode == 1 and "Traceback" not in run.stderr, run.stderr
    assert "has no camera to render through: set the scene camera" in run.stderr
    assert not (tmp_path / "out.mp4").exists()


def test_linked_and_overridden_armatures_are_refused_with_the_fix_before_any_work(blender, movie_file, tmp_path):
    """A library override's feature collection cannot change (it ended in 'TypeError:
    bpy_prop_collection.add(): not supported'), and a linked armature's keys are never saved (its
    solve said 'keyed 72 of 72' and saved nothing): both are refused up front, saying what to do."""
    import hashlib
    import json

    from scene_helpers import add_video_rig

    bpy = blender
    add_video_rig(bpy, movie_file)
    library = tmp_path / "library.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(library))
    bpy.ops.wm.read_homefile(app_template="")
    with bpy.data.libraries.load(str(library), link=True) as (_, linked):
        linked.objects = ["Rig"]
    rig = linked.objects[0]
    bpy.context.scene.collection.objects.link(rig)
    with pytest.raises(installed("errors").UserError, match="is linked from .*Make a library override"):
        installed("ops_solve").prepare(bpy.context, rig, 1, 4)
    rig.override_create(remap_local_usages=True)
    scene = tmp_path / "shot.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(scene))
    features = tmp_path / "lines.json"
    features.write_text(json.dumps({"format": "video_animation_studio.features", "version": 1, "image_size": [320, 240],
                                    "features": [{"frame": 1, "bone": "Shin.L", "kind": "line", "image": [[100, 100], [110, 150]]}]}))
    before = hashlib.md5(scene.read_bytes()).hexdigest()
    run = subprocess.run([sys.executable, "-m", "video_animation_studio", "features", "import", str(scene), "--armature", "Rig",
                          "--file", str(features), "--output", str(tmp_path / "out.blend")], capture_output=True, text=True, timeout=120)
    assert run.returncode == 1 and "Traceback" not in run.stderr and "internal error" not in run.stderr, run.stderr
    assert "is a library override: its feature lines live in" in run.stderr and "Make Local" in run.stderr
    assert hashlib.md5(scene.read_bytes()).hexdigest() == before and not (tmp_path / "out.blend").exists()
