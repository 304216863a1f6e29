"""The footage demo's feature lines (tests/data/footage/sports2d_walk_features.json), made from the
walker's labels as a user draws them: ``python tests/footage_features.py`` writes the file again.

The lines go on the sample walker's bones, found by body role (``sample_rigs.body_roles``): a joint
line per limb bone whose two joints are both placed (thigh hip->knee, shin knee->ankle, upper arm
shoulder->elbow, forearm elbow->wrist), and a point at the top of the head (Head's tail), the base
of the neck (Neck's head) and each big toe's tip (Toe's tail); occluded and outside joints give no
line. Clip pixels (884x496), scene frames (the clip's frame 0 on frame 1), source "drawn", and the
camera Sports2D guesses for its demo (2520 px at 1768 wide, 1260 px on the clip).
"""
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(os.path.dirname(HERE)))

from video_animation_studio.addon import demo_footage, features_io  # noqa: E402
from video_animation_studio.sample_rigs import body_roles, humanoid  # noqa: E402
from video_animation_studio.solver import Camera  # noqa: E402

PATH = os.path.join(HERE, "data", "footage", demo_footage.FEATURES_NAME)
SIZE = (884, 496)


def walker_bones():
    """({(role, side): bone}, {bone: length m}) of the sample walker."""
    names, parents, heads, tails, _ = humanoid.rest_arrays()
    roles = body_roles.recognise(names, parents, heads, tails)
    lengths = {n: float(np.linalg.norm(t - h)) for n, h, t in zip(names, heads, tails)}
    return demo_footage.body_bones(roles.names, roles.role, roles.side), lengths


def document():
    """The feature file's text, made from the labels."""
    bones, lengths = walker_bones()
    features = demo_footage.feature_lines(demo_footage.read_labels(), bones, lengths)
    camera = Camera(demo_footage.SPORTS2D_FOCAL_PX, (SIZE[0] / 2.0, SIZE[1] / 2.0))
    origins = tuple(features_io.Origin("drawn") for _ in features)
    return features_io.dump(features_io.FeatureFile(SIZE, camera, tuple(features), origins)) + "\n"


if __name__ == "__main__":
    with open(PATH, "w", encoding="utf-8") as f:
        f.write(document())
    print(f"wrote {PATH}")
