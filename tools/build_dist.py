"""Validate the manifest and build the extension zips with Blender's own extension tool.

The tool ships inside the ``bpy`` wheel, so no Blender binary is needed:
``python tools/build_dist.py --output-dir dist`` (run by ``make dist`` and by the tests).

OpenCV is bundled as the unmodified ``opencv-python-headless`` wheels from PyPI, one per platform,
and the build is split into one zip per platform. The wheels are downloaded once into
``build/wheels`` (checked against pinned SHA-256 sums, so a cached file is as good as a fresh one)
and the build runs offline afterwards. The source manifest lists no wheels, so the checkout stays
valid without them: the tree is staged in ``build/stage`` with a generated manifest that does.

Why 4.11.0.86: it is an abi3 build (one wheel for Python 3.11 and 3.13), its metadata accepts
numpy 1.26 (4.12 and later ask for numpy >= 2, which Blender 4.5 does not have), and it imports and
tracks with numpy 2.x in Blender 5.2 (``tests/addon/test_bundled_opencv.py`` runs on both lines).
numpy itself is never bundled: Blender ships it.
"""
import argparse
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "build"
WHEEL_CACHE = BUILD / "wheels"
OPENCV = ("opencv-python-headless", "4.11.0.86")
# Blender platform -> (pip --platform tag, wheel file, SHA-256 of that file on PyPI). macOS wheels
# of this release exist for macOS 13 and later only.
OPENCV_WHEELS = {
    "linux-x64": (
        "manylinux2014_x86_64",
        "opencv_python_headless-4.11.0.86-cp37-abi3-manylinux_2_17_x86_64.manylinux2014_x86_64.whl",
        "0e0a27c19dd1f40ddff94976cfe43066fbbe9dfbb2ec1907d66c19caef42a57b",
    ),
    "macos-x64": (
        "macosx_13_0_x86_64",
        "opencv_python_headless-4.11.0.86-cp37-abi3-macosx_13_0_x86_64.whl",
        "a66c1b286a9de872c343ee7c3553b084244299714ebb50fbdcd76f07ebbe6c81",
    ),
    "macos-arm64": (
        "macosx_13_0_arm64",
        "opencv_python_headless-4.11.0.86-cp37-abi3-macosx_13_0_arm64.whl",
        "48128188ade4a7e517237c8e1e11a9cdf5c282761473383e77beb875bb1e61ca",
    ),
    "windows-x64": (
        "win_amd64",
        "opencv_python_headless-4.11.0.86-cp37-abi3-win_amd64.whl",
        "6c304df9caa7a6a5710b91709dd4786bf20a74d57672b3c31f7033cc638174ca",
    ),
}


def blender_ext_tool():
    """Path of ``blender_ext.py`` inside the installed ``bpy`` wheel."""
    import bpy

    return os.path.join(bpy.utils.system_resource("SCRIPTS"), "addons_core", "bl_pkg", "cli", "blender_ext.py")


def _run_tool(*args):
    result = subprocess.run([sys.executable, blender_ext_tool(), *args], capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"blender_ext.py {args[0]} failed:\n{result.stdout}{result.stderr}")
    return result.stdout


def validate(source=ROOT):
    return _run_tool("validate", str(source))


def _sha256(path):
    digest = hashlib.sha256()
    with open(path, "rb") as file:
        for chunk in iter(lambda: file.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def fetch_wheels(cache=WHEEL_CACHE):
    """The OpenCV wheel of every platform, downloaded with pip unless already cached; {platform: path}.

    Raises RuntimeError when a download fails or a file does not match its pinned checksum.
    """
    cache = Path(cache)
    cache.mkdir(parents=True, exist_ok=True)
    name, version = OPENCV
    wheels = {}
    for platform, (pip_platform, filename, sha256) in OPENCV_WHEELS.items():
        path = cache / filename
        if not path.is_file():
            # Into a private folder first, so a build running at the same time never sees half a file.
            with tempfile.TemporaryDirectory(dir=cache) as download:
                result = subprocess.run(
                    [
                        sys.executable, "-m", "pip", "download", "--quiet", "--disable-pip-version-check",
                        "--only-binary=:all:", "--no-deps", "--implementation", "cp", "--python-version", "3.11",
                        "--platform", pip_platform, "--dest", download, f"{name}=={version}",
                    ],
                    capture_output=True,
                    text=True,
                )
                if result.returncode != 0 or not (Path(download) / filename).is_file():
                    raise RuntimeError(f"could not download {filename} from PyPI (needed once, then cached in {cache}):\n{result.stderr}")
                os.replace(Path(download) / filename, path)
        if _sha256(path) != sha256:
            raise RuntimeError(f"{path} is not the file PyPI publishes (SHA-256 differs): delete it and build again")
        wheels[platform] = path
    return wheels


def _staged_manifest(text, wheels):
    """The manifest with ``wheels`` and ``platforms`` added among its top-level keys."""
    lines = text.splitlines()
    first_table = next(i for i, line in enumerate(lines) if line.startswith("["))
    added = [
        "platforms = [" + ", ".join(f'"{platform}"' for platform in wheels) + "]",
        "wheels = [" + ", ".join(f'"./wheels/{path.name}"' for path in wheels.values()) + "]",
        "",
    ]
    return "\n".join(lines[:first_table] + added + lines[first_table:]) + "\n"


def stage(source, wheels, stage_dir):
    """Copy the package source and the wheels into ``stage_dir`` with a manifest listing the wheels.

    Top-level folders the manifest excludes from the package (virtual environments, build output)
    are not copied at all; Blender's tool applies the rest of the exclusion patterns.
    """
    source, stage_dir = Path(source), Path(stage_dir)
    manifest = (source / "blender_manifest.toml").read_text()
    excluded = {p.strip("/") for p in tomllib.loads(manifest)["build"]["paths_exclude_pattern"] if p.startswith("/")}
    shutil.copytree(source, stage_dir, ignore=lambda folder, names: excluded & set(names) if Path(folder) == source else ())
    (stage_dir / "wheels").mkdir()
    for path in wheels.values():
        shutil.copy2(path, stage_dir / "wheels" / path.name)
    (stage_dir / "blender_manifest.toml").write_text(_staged_manifest(manifest, wheels))
    return stage_dir


def build(output_dir, source=ROOT):
    """Build one zip per platform (each with its OpenCV wheel) into ``output_dir``; return their paths."""
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    validate(source)
    wheels = fetch_wheels()
    BUILD.mkdir(exist_ok=True)
    # A private stage per build: the test runs of both Blender lines may build at the same time.
    with tempfile.TemporaryDirectory(dir=BUILD, prefix="stage-") as folder:
        staged = stage(source, wheels, Path(folder) / "package")
        validate(staged)
        out = _run_tool("build", "--split-platforms", "--source-dir", str(staged), "--output-dir", str(output_dir))
    # The tool reports "created:" for the last package only; every package gets a "building:" line.
    zips = [output_dir / line.partition(": ")[2] for line in out.splitlines() if line.startswith("building: ")]
    if not zips or not all(path.is_file() for path in zips):
        raise RuntimeError(f"blender_ext.py build reported no package:\n{out}")
    return zips


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--output-dir", default=str(ROOT / "dist"))
    args = parser.parse_args(argv)
    for path in build(args.output_dir):
        print(f"built {path} ({path.stat().st_size / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
