"""``python -m video_animation_studio <command>``: the same command line as ``blender -c video_animation_studio``."""
import sys

from .addon.cli import main

sys.exit(main(sys.argv[1:]))
