"""The command line through its Python-module door (``python -m video_animation_studio``)."""
import subprocess
import sys

import bpy

from video_animation_studio.addon import cli

COMMANDS = ("demo", "solve", "track", "render", "features", "retarget")


def _run(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "video_animation_studio", *args], capture_output=True, text=True, cwd=cwd, timeout=120
    )


def test_help_lists_every_command(tmp_path):
    # From an unrelated folder: the editable install makes the package importable anywhere.
    result = _run("--help", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    for command in COMMANDS:
        assert command in result.stdout


def test_unknown_command_exits_2_with_usage_on_stderr(tmp_path):
    result = _run("dance", cwd=tmp_path)
    assert result.returncode == 2
    assert result.stderr.startswith("usage: video_animation_studio")
    assert "invalid choice: 'dance'" in result.stderr
    assert result.stdout == ""


def test_bad_frame_range_is_usage_error():
    assert cli.main(["solve", "x.blend", "--armature", "A", "--camera", "C", "--frames", "9-3", "--output", "o.blend"]) == 2


def test_registered_as_blender_cli_command(installed_extension):
    import importlib

    import addon_utils

    installed_cli = importlib.import_module(installed_extension + ".addon.cli")
    assert installed_cli._cli_handle is not None, "enabling the extension did not register its command line"
    addon_utils.disable(installed_extension, default_set=True)
    assert installed_cli._cli_handle is None, "disabling the extension left its command line registered"
    addon_utils.enable(installed_extension, default_set=True)
    installed_cli = importlib.import_module(installed_extension + ".addon.cli")
    assert installed_cli._cli_handle is not None


def test_an_output_folder_that_does_not_exist_is_refused_before_any_work(tmp_path):
    """A typo in --output must not cost a whole track or solve: refused first, with the fix."""
    missing = tmp_path / "no_such_folder" / "out.blend"
    for command in (["track", "missing.blend", "--armature", "A", "--frames", "1-5", "--output", str(missing)],
                    ["solve", "missing.blend", "--armature", "A", "--camera", "C", "--frames", "1-5", "--output", str(missing)]):
        result = _run(*command, cwd=tmp_path)
        assert result.returncode == 1, result.stderr
        assert "no_such_folder' does not exist" in result.stderr and "--output" in result.stderr, result.stderr
        assert "Scene file not found" not in result.stderr, "the output should be checked before the scene is opened"


def _actions(parser, where="video_animation_studio"):
    """(where, action) of every argument of ``parser`` and of its subcommands, all the way down."""
    import argparse

    for action in parser._actions:
        yield where, action
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _actions(sub, f"{where} {name}")


def test_every_option_of_every_command_has_help():
    actions = list(_actions(cli.build_parser()))
    assert len(actions) > 40, "the walk did not reach the subcommands"
    missing = [f"{where}: {action.option_strings or action.dest}" for where, action in actions if not action.help]
    assert missing == []


def test_blenders_own_output_goes_to_the_log_and_the_summaries_keep_the_terminal(tmp_path):
    """What Blender writes to the descriptors 1 and 2 (its 'Saved:' lines, EGL warnings) and its
    operators' reports, which it prints through Python's sys.stdout ('Info: Saved copy as ...',
    which every command that saves a .blend left on the terminal), land in the log; the command's
    summary (terminal.say) and stderr still reach the terminal, and all is back afterwards."""
    blend = tmp_path / "copy.blend"
    script = (
        "import os, sys\n"
        "from video_animation_studio.addon import cli, terminal\n"
        f"with cli.blender_output_to({str(tmp_path / 'blender.log')!r}):\n"
        "    import bpy\n"
        "    os.write(1, b\"Saved: '/tmp/000001.png'\\n\"); os.write(2, b'EGL Error (0x3009)\\n')\n"
        f"    bpy.ops.wm.save_as_mainfile(filepath={str(blend)!r}, copy=True)\n"
        "    terminal.say('summary'); print('progress', file=sys.stderr)\n"
        "os.write(1, b'after\\n'); print('printed after')\n"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert result.returncode == 0, result.stderr
    assert (result.stdout, result.stderr) == ("summary\nafter\nprinted after\n", "progress\n")
    log = (tmp_path / "blender.log").read_text()
    assert "Saved: '/tmp/000001.png'\nEGL Error (0x3009)\n" in log and "Info: Saved copy as" in log, log
    assert blend.is_file()


def test_the_blender_log_folder_is_not_named_like_the_package():
    """A folder called video_animation_studio in the temporary directory would shadow the package for
    'python -m video_animation_studio' run there (as errors.logged's folder once did)."""
    import os

    assert os.path.basename(os.path.dirname(cli.BLENDER_LOG)) != "video_animation_studio"
