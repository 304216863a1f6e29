"""Do two versions of the solver give the same sequence solves? For changes made for speed alone.

The forward pass is chaotic (a last-bit change of the search moves the 300-frame walk by tens of
mm), so a speed change is kept only if every pose stays the same. This saves the solves of
``skeleton_bench``'s sequence rows (CMU walk, three-quarter view, 1 px noise, seed 4, 300 frames):
``user`` the user rig and body model from rest, ``hand`` the hand-tuned rig from its first pose,
``both`` the user rig both ways with smoothing. Per frame: local rotations and locations,
iterations, flip costs, bone statuses and feature residuals.

    python tests/bench/sequence_identity.py save OUT.npz [user hand both]
    python tests/bench/sequence_identity.py compare A.npz B.npz [--tolerance 1e-12]

Run ``save`` once per version, each with the interpreter and package of its own checkout (a
worktree's editable install, or ``PYTHONPATH`` at a folder holding ``video_animation_studio``),
then ``compare``: the largest absolute difference of each array, exit status 1 if one exceeds the
tolerance or differs in shape. Needs ../shared/data (the CMU walk).
"""
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "solver"))

CASES = ("user", "hand", "both")
STATUSES = ("solved", "prior", "ambiguous", "failed")


def save(path, cases):
    import video_animation_studio
    from video_animation_studio.sample_rigs.body_roles import recognise
    from video_animation_studio.solver.anatomy import body_model
    from video_animation_studio.solver.sequence import solve_sequence
    from skeleton_scenes import load_walk, walk_camera, walk_features
    from user_rigs import cmu_user_rig

    print(f"package: {os.path.dirname(video_animation_studio.__file__)}")
    rig = load_walk(step=3)
    camera, cfa = walk_camera(rig, "three_quarter")
    fs = walk_features(rig, camera, cfa, "joints", noise_px=1.0, seed=4)
    frames = fs.frames[:300]
    user = cmu_user_rig(step=3)
    roles = recognise(user.skeleton.names, user.skeleton.parents, user.skeleton.heads, user.skeleton.tails)
    model = body_model(user.skeleton, roles.role, roles.side).skeleton
    user_fs = walk_features(user, camera, cfa, "joints", noise_px=1.0, seed=4)
    solves = {
        "user": lambda: solve_sequence(model, camera, cfa, user_fs, frames),
        "hand": lambda: solve_sequence(rig.skeleton, camera, cfa, fs, frames, initial=rig.poses[0]),
        "both": lambda: solve_sequence(model, camera, cfa, user_fs, frames, both_ways=True, smooth=True),
    }
    out = {}
    for name in cases:
        t = time.process_time()
        results = solves[name]().results
        print(f"{name}: {len(results)} frames, {time.process_time() - t:.2f} s CPU")
        out[f"{name}_rotations"] = np.stack([r.pose.rotations for r in results])
        out[f"{name}_locations"] = np.stack([r.pose.locations for r in results])
        out[f"{name}_iterations"] = np.array([r.iterations for r in results])
        out[f"{name}_flip_cost"] = np.stack([np.nan_to_num(r.flip_cost, posinf=1e300) for r in results])
        out[f"{name}_bone_status"] = np.array([[STATUSES.index(s) for s in r.bone_status] for r in results])
        out[f"{name}_residuals_px"] = np.stack([r.residuals_px for r in results])
    np.savez(path, **out)


def compare(path_a, path_b, tolerance):
    a, b = np.load(path_a), np.load(path_b)
    same = True
    for key in sorted(set(a.files) | set(b.files)):
        if key not in a.files or key not in b.files:
            print(f"{key:24s} only in {path_a if key in a.files else path_b}")
            same = False
        elif a[key].shape != b[key].shape:
            print(f"{key:24s} shapes differ: {a[key].shape} against {b[key].shape}")
            same = False
        else:
            diff = float(np.abs(a[key].astype(float) - b[key].astype(float)).max())
            print(f"{key:24s} max abs difference {diff:.3g}")
            same &= diff <= tolerance
    print("same" if same else f"DIFFERENT (tolerance {tolerance:g})")
    return same


def main(argv):
    if len(argv) >= 2 and argv[0] == "save":
        cases = argv[2:] or list(CASES)
        unknown = [c for c in cases if c not in CASES]
        if unknown:
            sys.exit(f"unknown case {unknown[0]!r}: the cases are {', '.join(CASES)}")
        save(argv[1], cases)
        return 0
    if len(argv) in (3, 5) and argv[0] == "compare" and (len(argv) == 3 or argv[3] == "--tolerance"):
        return 0 if compare(argv[1], argv[2], float(argv[4]) if len(argv) == 5 else 1e-12) else 1
    sys.exit(__doc__.split("\n\n")[2])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
