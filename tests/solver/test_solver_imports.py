"""solver/ is pure NumPy: importing it must not pull in Blender or OpenCV."""
import ast
import pathlib
import subprocess
import sys

import video_animation_studio.solver as solver

_FORBIDDEN = ("bpy", "mathutils", "cv2")


def test_importing_the_solver_loads_neither_blender_nor_opencv():
    code = (
        "import sys, video_animation_studio.solver as s; "
        "s.fit_pose, s.fit_pose_batch, s.Camera, s.Pose; "
        f"print(sorted(m for m in sys.modules if m.split('.')[0] in {_FORBIDDEN!r}))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_no_solver_module_imports_blender_or_opencv():
    folder = pathlib.Path(solver.__file__).parent
    offenders = []
    for path in sorted(folder.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module or ""]
            else:
                continue
            offenders += [f"{path.name}:{node.lineno} imports {n}" for n in names if n.split(".")[0] in _FORBIDDEN]
    assert len(list(folder.glob("*.py"))) >= 4
    assert not offenders, offenders
