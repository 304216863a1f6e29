"""Foot lock survey: the demo's solve re-run with the foot lock and the plant pass on and off.

Opens the ``walk.blend`` that ``make demo`` writes, clears the Actor's solve and solves it again
from the same tracked lines with the Actor's own settings (what Solve Scene Range does, the depth
review left out), once per row, and measures it as ``addon/demo.py`` does: the mean joint error
against the Truth rig and the planted feet's slide (``demo._foot_slides``). The default row
reproduces the demo's ``report.json`` figures. Detection: the plant pass's held points
(``SequenceResult.planted``) against the truth's contacts (a contact point moving under 5 mm a
frame, within 4 cm of the floor on both frames), pairs of frames x contact points.

Not part of ``make bench`` (a survey, not a speed target; about 20 s after ``make demo``).

    .venv/bin/python tests/bench/foot_lock_survey.py [output/demo/walk.blend]
"""
import dataclasses
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_BLEND = os.path.join(HERE, "..", "..", "output", "demo", "walk.blend")

ROWS = (
    ("neither", dict(lock_sigma_m=None, plant_sigma_m=None)),
    ("lock only", dict(plant_sigma_m=None)),
    ("plant pass only", dict(lock_sigma_m=None)),
    ("lock + plant pass (default)", {}),
)


def truth_points(job, names, truth_joints, world, ground):
    """(F, K, 3) the truth's contact points in the solver's armature space (points along each bone's axis)."""
    from video_animation_studio.solver.objective import contact_points

    bones, local, _, _ = contact_points(job.skeleton, ground)
    ends = truth_joints.reshape(len(truth_joints), -1, 2, 3)
    inverse = np.linalg.inv(world)
    ends = (ends @ inverse[:3, :3].T + inverse[:3, 3]) * job.scale
    rows = [names.index(job.skeleton.names[b]) for b in bones]
    along = local[:, 1] / job.skeleton.lengths[bones]
    return ends[:, rows, 0] + (ends[:, rows, 1] - ends[:, rows, 0]) * along[:, None]


def main(path):
    from video_animation_studio.addon import ops_solve
    from video_animation_studio.addon.commands._scene import open_scene
    from video_animation_studio.addon.demo import _foot_slides, _joints
    from video_animation_studio.addon.errors import UserError
    from video_animation_studio.solver.objective import contact_points

    if not os.path.isfile(path):
        sys.exit(f"{path} not found: run `make demo` first, or give the demo's walk.blend")
    try:
        bpy = open_scene(path)
    except UserError as exc:
        sys.exit(str(exc))
    scene = bpy.context.scene
    actor, truth = bpy.data.objects.get("Actor"), bpy.data.objects.get("Truth")
    if actor is None or truth is None:
        sys.exit(f"{path} has no Actor and Truth: give the walk.blend that `make demo` writes")
    frames = list(range(scene.frame_start, scene.frame_end + 1))
    truth_joints = []
    for frame in frames:
        scene.frame_set(frame)
        truth_joints.append(_joints(truth))
    truth_joints = np.array(truth_joints)
    bpy.context.view_layer.objects.active = actor
    print(f"foot lock survey: {path}, {len(frames)} frames")
    print(f"{'row':<30} {'slide mm/frame':>14} {'MPJPE mm':>9} {'precision':>9} {'recall':>7} {'kept':>9} {'solve CPU s':>12}")
    for label, changes in ROWS:
        actor.animation_data_clear()  # the Actor as the demo added it: no keys, at rest
        for bone in actor.pose.bones:
            bone.matrix_basis.identity()
        job = ops_solve.prepare(bpy.context, actor, frames[0], frames[-1])
        ground = dataclasses.replace(job.settings.ground, **changes)
        job.settings = dataclasses.replace(job.settings, ground=ground)
        started = time.process_time()
        sequence = ops_solve.run(job)
        seconds = time.process_time() - started
        ops_solve.apply(actor, job, sequence.results)
        solved = []
        for frame in frames:
            scene.frame_set(frame)
            solved.append(_joints(actor))
        solved = np.array(solved)
        error = 1000.0 * np.linalg.norm(solved - truth_joints, axis=-1).mean()
        slides = [s for s in _foot_slides(actor, truth_joints, solved) if s is not None]
        precision = recall = "-"
        if sequence.planted is not None:
            X = truth_points(job, [b.name for b in actor.pose.bones], truth_joints, np.array(actor.matrix_world), ground)
            _, _, normal, offset = contact_points(job.skeleton, ground)
            height = X @ normal - offset
            contact = (np.linalg.norm(X[1:] - X[:-1], axis=-1) < 0.005) & (height[1:] < 0.04) & (height[:-1] < 0.04)
            held = sequence.planted[1:]
            precision = f"{(held & contact).sum() / max(held.sum(), 1):.2f}"
            recall = f"{(held & contact).sum() / max(contact.sum(), 1):.2f}"
        kept = "backward" if sequence.backward else "forward"
        print(f"{label:<30} {np.mean(slides):>14.1f} {error:>9.1f} {precision:>9} {recall:>7} {kept:>9} {seconds:>12.1f}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else DEFAULT_BLEND)
