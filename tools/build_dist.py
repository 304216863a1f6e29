"""Validate the manifest and build the extension zip with Blender's own extension tool.

The tool ships inside the ``bpy`` wheel, so no Blender binary is needed:
``python tools/build_dist.py --output-dir dist`` (run by ``make dist`` and by the tests).
"""
import argparse
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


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


def build(output_dir, source=ROOT):
    """Build the zip(s) into ``output_dir``; return their paths."""
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    validate(source)
    out = _run_tool("build", "--source-dir", str(source), "--output-dir", str(output_dir))
    zips = [Path(line.split('"')[1]) for line in out.splitlines() if line.startswith("created:")]
    if not zips:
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
