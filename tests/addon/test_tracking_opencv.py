"""OpenCV ships inside the extension, and without it tracking is disabled while the rest works.

Both need a Python in which ``cv2`` is not importable, although these environments have it: the
child process runs with ``-S`` (no site-packages) and a folder of links to everything in
site-packages except OpenCV and this project's editable install, so ``import cv2`` fails in it
unless something puts another OpenCV on the path. The child asserts that first.
"""
import json
import subprocess
import sys
import sysconfig
import textwrap
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
_HIDDEN = ("cv2", "opencv", "video_animation_studio", "__editable__")

_PRELUDE = """
import json, sys
try:
    import cv2
except ImportError:
    pass
else:
    sys.exit("cv2 is importable before the test starts: " + cv2.__file__)
import bpy
"""


@pytest.fixture(scope="module")
def site_without_opencv(tmp_path_factory):
    folder = tmp_path_factory.mktemp("site-without-opencv")
    for entry in Path(sysconfig.get_paths()["purelib"]).iterdir():
        if not entry.name.startswith(_HIDDEN):
            (folder / entry.name).symlink_to(entry)
    return folder


def _run_isolated(site, user_resources, code, *args):
    """Run ``code`` in a Python that sees ``site`` only; return the JSON it prints last."""
    env = {"PYTHONPATH": str(site), "BLENDER_USER_RESOURCES": str(user_resources), "PATH": "/usr/bin:/bin"}
    result = subprocess.run(
        [sys.executable, "-S", "-c", _PRELUDE + textwrap.dedent(code), *args],
        capture_output=True, text=True, timeout=180, env=env,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_linux_zip_holds_the_opencv_wheel_and_lists_it(extension_zip):
    assert "linux_x64" in extension_zip.name
    with zipfile.ZipFile(extension_zip) as archive:
        names = archive.namelist()
        manifest = archive.read("blender_manifest.toml").decode()
    wheels = [name for name in names if name.endswith(".whl")]
    assert wheels == ["wheels/opencv_python_headless-4.11.0.86-cp37-abi3-manylinux_2_17_x86_64.manylinux2014_x86_64.whl"]
    assert 'platforms = ["linux-x64"]' in manifest and wheels[0] in manifest


def test_installed_extension_imports_cv2_from_its_bundled_wheel(extension_zip, site_without_opencv, tmp_path):
    code = """
        result = bpy.ops.extensions.package_install_files(filepath=sys.argv[1], repo="user_default", enable_on_install=True)
        import importlib
        import cv2, numpy
        ops_track = importlib.import_module("bl_ext.user_default.video_animation_studio.addon.ops_track")
        pose_model = importlib.import_module("bl_ext.user_default.video_animation_studio.addon.tracker.pose_model")
        # The pose model through the bundled OpenCV: an empty grey frame holds no person.
        empty = pose_model.detect(numpy.full((360, 640, 3), 90, numpy.uint8), ((320.0, 180.0), 300.0))
        print(json.dumps({
            "result": sorted(result), "cv2": cv2.__file__, "version": cv2.__version__, "numpy": numpy.__version__,
            "extensions": bpy.utils.user_resource("EXTENSIONS"), "reason": ops_track.tracking_unavailable_reason(),
            "pose_model": pose_model.MODEL_PATH, "presence": empty.presence, "landmarks": empty.xy.shape,
        }))
    """
    out = _run_isolated(site_without_opencv, tmp_path, code, str(extension_zip))
    print(f"\nbundled OpenCV {out['version']} with numpy {out['numpy']}: {out['cv2']}")
    assert out["result"] == ["FINISHED"]
    assert out["version"] == "4.11.0"
    assert out["cv2"].startswith(str(Path(out["extensions"]) / ".local")), out["cv2"]
    assert out["reason"] is None
    assert out["pose_model"].startswith(out["extensions"]) and out["landmarks"] == [21, 2] and out["presence"] < 0.5, out


def test_without_opencv_tracking_is_disabled_and_says_why(site_without_opencv, tmp_path, movie_file):
    # The extension from the source tree, with nothing installed that could bring OpenCV along.
    site = tmp_path / "site"
    site.mkdir()
    for entry in site_without_opencv.iterdir():
        (site / entry.name).symlink_to(entry.resolve())
    (site / "video_animation_studio").symlink_to(ROOT)
    code = """
        import video_animation_studio
        video_animation_studio.register()
        from video_animation_studio.addon import ops_track
        rig = bpy.data.objects.new("Rig", bpy.data.armatures.new("Rig"))
        bpy.context.scene.collection.objects.link(rig)
        bpy.context.view_layer.objects.active = rig
        loaded = bpy.ops.vas.load_video(filepath=sys.argv[1])
        try:
            bpy.ops.vas.track_features()
            refused = ""
        except RuntimeError as exc:
            refused = str(exc)
        print(json.dumps({
            "loaded": sorted(loaded), "poll": bpy.ops.vas.track_features.poll(), "refused": refused,
            "reason": ops_track.tracking_unavailable_reason(),
            "description": ops_track.VAS_OT_track_features.description(bpy.context, None),
        }))
        # bpy 4.5 as a module hangs or crashes on exit with the classes still registered.
        video_animation_studio.unregister()
    """
    out = _run_isolated(site, tmp_path / "user", code, str(movie_file))
    assert out["loaded"] == ["FINISHED"], "loading a video must work without OpenCV"
    assert out["poll"] is False
    assert "OpenCV (cv2) could not be loaded" in out["reason"]
    assert out["reason"] in out["refused"] and out["reason"] in out["description"]
