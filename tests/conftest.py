"""Shared fixtures. Blender is only imported by the fixtures that need it.

Blender reads BLENDER_USER_RESOURCES when ``bpy`` is first imported, so it is pointed at a fresh
temporary folder here, before any test module runs: the extension is installed into it the way
Blender installs extensions, and the developer's own Blender settings are never touched.
"""
import atexit
import os
import shutil
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MODULE = "bl_ext.user_default.video_animation_studio"
SHARED_DATA = ROOT.parent / "shared" / "data"

_user_resources = tempfile.mkdtemp(prefix="vas-blender-user-")
os.environ["BLENDER_USER_RESOURCES"] = _user_resources
atexit.register(shutil.rmtree, _user_resources, True)


def pytest_report_header(config):
    if "bpy" in sys.modules or _bpy_available():
        import bpy

        return f"Blender {bpy.app.version_string} (bpy module), Python {sys.version.split()[0]}"
    return f"Python {sys.version.split()[0]}, bpy not importable"


def _bpy_available():
    import importlib.util

    try:
        return importlib.util.find_spec("bpy") is not None
    except ImportError:
        return False


@pytest.fixture(scope="session")
def extension_zip(tmp_path_factory):
    """The extension built from this checkout by Blender's own tool."""
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        import build_dist
    finally:
        sys.path.pop(0)
    zips = build_dist.build(tmp_path_factory.mktemp("dist"))
    # With bundled wheels the build splits per platform; these machines are Linux x86_64.
    return next((p for p in zips if "linux_x64" in p.name), zips[0])


@pytest.fixture(scope="session")
def installed_extension(extension_zip):
    """Install and enable the zip as Blender does; return the enabled package name."""
    import bpy

    result = bpy.ops.extensions.package_install_files(
        filepath=str(extension_zip), repo="user_default", enable_on_install=True
    )
    assert result == {"FINISHED"}, result
    assert MODULE in bpy.context.preferences.addons, "the extension installed but is not enabled"
    return MODULE


@pytest.fixture
def blender(installed_extension):
    """A fresh default scene with the installed extension enabled; returns ``bpy``."""
    import bpy

    bpy.ops.wm.read_homefile(app_template="")
    assert installed_extension in bpy.context.preferences.addons
    return bpy


@pytest.fixture(scope="session")
def movie_file(tmp_path_factory):
    """A real 48-frame 320x240 MP4 at 24 fps written by OpenCV, with a moving square."""
    import cv2
    import numpy as np

    path = tmp_path_factory.mktemp("video") / "walk.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 24.0, (320, 240))
    assert writer.isOpened(), "OpenCV could not open an MP4 writer"
    for i in range(48):
        frame = np.full((240, 320, 3), 40, np.uint8)
        cv2.rectangle(frame, (20 + 4 * i, 100), (60 + 4 * i, 140), (230, 230, 230), -1)
        writer.write(frame)
    writer.release()
    return path
