"""The walking demo's pipeline, shortened: film, track, solve, render, compare with the truth."""
import importlib
import json

import cv2
import numpy as np
import pytest

FRAMES = 24


@pytest.fixture(scope="module")
def demo(installed_extension, tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    summary = importlib.import_module(installed_extension + ".addon.demo").run_demo(str(out), frames=FRAMES)
    print(f"\ndemo on {FRAMES} frames: {summary}")
    return out, summary


def test_demo_fits_the_video(demo):
    # What the pipeline reaches today, as a guard against regressions (figures in the closing note).
    _, summary = demo
    assert summary["frames"] == FRAMES
    # Measured 0.92 / 0.95 px, IoU 0.922 / 0.917, 43.4 / 46.1 mm (Blender 5.2 / 4.5, with the body
    # model and the Depth Pull; 54.6 / 55.1 mm without the pull, 58.7 / 59.2 mm without the body model
    # either, 73.3 / 78.1 mm before the hinge-aware mirrors), 92 % of it
    # along the line of sight; which limb lands on its
    # mirror branch is chaotic (six noise draws on 5.2 before them: 61-192 mm), hence the margin.
    assert summary["reprojection_rms_px"] <= 2.0, summary
    assert summary["silhouette_iou"] >= 0.85, summary
    assert summary["mpjpe_mm"] <= 150.0, summary
    # The confidence is what the panel lists lines by: the bad tracks must be among the doubted.
    assert summary["tracking_p95_trusted_px"] <= 2.5 and summary["tracking_doubted_share"] <= 0.3, summary
    # The doubt follows the worst joint: on the full 72 frames r 0.62 / 0.53 against the residual's
    # 0.12 / 0.11 on 5.2 / 4.5. On these 24 frames only 0.35 / 0.32 against 0.38 / 0.25 (0.22 / 0.32
    # before the stance slide weighed the legs): positive, but not always better than the residual here.
    assert summary["doubt_px_worst_joint_r"] >= 0.2, summary


@pytest.mark.xfail(strict=True, reason="issue 6 target not reached: single-view depth and limb flips drift "
                   "(about 55 mm mean joint error, nearly all of it in depth; IoU 0.92 on 24 frames)")
def test_demo_meets_the_issue_accuracy_target(demo):
    _, summary = demo
    assert summary["silhouette_iou"] >= 0.9 and summary["mpjpe_mm"] <= 30.0, summary


def test_the_demo_can_leave_the_doubted_lines_out(demo, installed_extension, tmp_path):
    _, default = demo
    assert not default["leave_doubted_out"] and default["tracked_lines_used"] == default["tracked_lines"]
    summary = importlib.import_module(installed_extension + ".addon.demo").run_demo(str(tmp_path), frames=FRAMES,
                                                                                  leave_doubted_out=True)
    print(f"\ndemo on {FRAMES} frames, doubted lines left out: {summary}")
    # The same lines are tracked (the same draw); the doubted ones, and only they, are not used.
    assert summary["tracked_lines"] == default["tracked_lines"] and summary["leave_doubted_out"]
    doubted = round(summary["tracked_lines"] * summary["tracking_doubted_share"])
    assert doubted > 0 and summary["tracked_lines_used"] == summary["tracked_lines"] - doubted
    # Measured 58.3 mm / IoU 0.905 (Blender 5.2) and 61.5 / 0.903 (4.5), against 58.7 / 0.919 and
    # 59.2 / 0.917 with them: guards, as above.
    assert summary["silhouette_iou"] >= 0.85 and summary["mpjpe_mm"] <= 150.0, summary


def test_tracking_on_the_rendered_walker_meets_the_issue_target(demo):
    # Issue 7: median <= 2 px, p95 <= 6 px. Measured 1.00 / 3.74 px (Blender 5.2), 0.95 / 4.55 px
    # (4.5): held at today's level with a margin, which keeps the issue's target too.
    _, summary = demo
    assert summary["tracking_median_px"] <= 1.5 and summary["tracking_p95_px"] <= 5.5, summary


def test_demo_writes_every_output(demo):
    out, summary = demo
    report = json.loads((out / "report.json").read_text())
    assert report["summary"] == summary
    assert [f["frame"] for f in report["frames"]] == list(range(1, FRAMES + 1))
    # The joint error split into the root's, the pose's relative to it and the part along the
    # camera's line of sight; a component of an error is never longer than the error itself.
    for figures in report["frames"] + [summary]:
        assert figures["depth_error_mm"] <= figures["mpjpe_mm"] + 1e-9, figures
        assert 0.0 <= figures["root_error_mm"] and 0.0 <= figures["root_relative_mpjpe_mm"], figures
    for name in ("input.mp4", "result.mp4"):
        video = cv2.VideoCapture(str(out / name))
        assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == FRAMES, name
        assert (video.get(cv2.CAP_PROP_FRAME_WIDTH), video.get(cv2.CAP_PROP_FRAME_HEIGHT)) == (640, 360), name
        video.release()
    sheet = cv2.imread(str(out / "contact_sheet.png"))
    assert sheet is not None and sheet.shape[1] > sheet.shape[0]


def test_demo_blend_holds_truth_actor_clip_and_camera(demo, blender, installed_extension):
    out, _ = demo
    bpy = blender
    bpy.ops.wm.open_mainfile(filepath=str(out / "walk.blend"))
    assert {"Truth", "Actor", "Video Camera"} <= set(bpy.data.objects.keys())
    actor = bpy.data.objects["Actor"]
    assert actor.vas.clip is not None and actor.vas.clip.frame_duration == FRAMES
    assert importlib.import_module(installed_extension + ".addon.keying").solve_strip(actor) is not None, "the solve keyed its own action"
    assert bpy.context.scene.camera.name == "Video Camera"


def test_the_demo_uses_only_settings_a_ui_user_gets(demo, blender, installed_extension):
    """Issue 24 item 2: every setting the report lists is what a Sample Walker added from the Add
    menu has, so the demo's figures are the defaults'."""
    out, _ = demo
    report = json.loads((out / "report.json").read_text())
    demo_module = importlib.import_module(installed_extension + ".addon.demo")
    assert set(demo_module.NAMED_SETTINGS) <= set(report["settings"]), report["settings"]
    bpy = blender
    assert bpy.ops.vas.add_sample_rig() == {"FINISHED"}
    walker = bpy.context.active_object
    assert report["settings"] == demo_module.settings_of(walker), "the demo used a setting a UI user would not have"
    assert report["settings"]["use_ground"] and walker.vas.use_ground, "Feet on Floor is on for the Sample Walker"


def test_a_run_with_the_ui_defaults_reaches_the_demos_figure(demo, blender, installed_extension):
    """The demo's drawn lines given to a Sample Walker added from the Add menu, as the draw tool makes
    them, then the Track and Solve Scene Range buttons with their defaults: the mean joint error is
    the report's within 10 %."""
    import numpy as np

    out, summary = demo
    bpy = blender
    addon = installed_extension + ".addon."
    draw_tool, ops_features = (importlib.import_module(addon + name) for name in ("draw_tool", "ops_features"))
    ops_track, demo_module = importlib.import_module(addon + "ops_track"), importlib.import_module(addon + "demo")
    bpy.ops.wm.open_mainfile(filepath=str(out / "walk.blend"))
    scene, truth, actor = bpy.context.scene, bpy.data.objects["Truth"], bpy.data.objects["Actor"]
    scene.cursor.location = (0.0, 0.0, 0.0)
    assert bpy.ops.vas.add_sample_rig() == {"FINISHED"}
    walker = bpy.context.active_object
    assert bpy.ops.vas.load_video(filepath=bpy.path.abspath(actor.vas.clip.filepath)) == {"FINISHED"}
    walker.vas.camera = scene.camera
    drawn = [(f.frame, f.bone, tuple(f.image)) for f in actor.vas.features if f.source == 'DRAWN']
    assert len(drawn) == 21 * 3, "21 bones on frames 1, 13 and 24"
    for frame, bone, image in drawn:
        state = draw_tool.begin(draw_tool.DRAG_LINES, bone, frame, walker.vas.draw_joint_lines)
        ops_features.apply_edit(walker.vas.features, frame, draw_tool.AddLine(bone, image[:2], image[2:], state.joints, True))
    first, last = ops_track.tracking_frame_range(bpy.context)
    assert bpy.ops.vas.track_features(frame_start=first, frame_end=last) == {"FINISHED"}
    assert bpy.ops.vas.solve(frame_start=scene.frame_start, frame_end=scene.frame_end) == {"FINISHED"}
    errors = []
    for frame in range(1, FRAMES + 1):
        scene.frame_set(frame)
        errors.append(np.linalg.norm(demo_module._joints(walker) - demo_module._joints(truth), axis=1).mean() * 1000.0)
    mpjpe = float(np.mean(errors))
    print(f"\nUI defaults on {FRAMES} frames: {mpjpe:.1f} mm against the demo's {summary['mpjpe_mm']:.1f} mm")
    assert abs(mpjpe - summary["mpjpe_mm"]) <= 0.1 * summary["mpjpe_mm"], (mpjpe, summary["mpjpe_mm"])


def test_demo_writes_the_side_view_and_the_curves(demo, installed_extension):
    out, summary = demo
    module = importlib.import_module(installed_extension + ".addon.demo")
    report = json.loads((out / "report.json").read_text())
    assert {"side.mp4", "curves.png"} <= set(report["outputs"]) and set(report["outputs"]) == set(module.OUTPUTS)
    video = cv2.VideoCapture(str(out / "side.mp4"))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == FRAMES
    assert (video.get(cv2.CAP_PROP_FRAME_WIDTH), video.get(cv2.CAP_PROP_FRAME_HEIGHT)) == module.SIDE_VIEW_SIZE
    ok, frame = video.read()
    video.release()
    # Both rigs are drawn in their colours (the bone lines at least, under any engine).
    for rgb in (module.TRUTH_RGB, module.ACTOR_RGB):
        near = np.abs(frame.astype(int) - np.array(module._bgr(rgb))).max(axis=-1) < 40
        assert ok and near.sum() > 100, rgb
    curves = cv2.imread(str(out / "curves.png"))
    assert curves is not None and curves.shape[:2] == module.CURVES_SIZE[::-1]
    # Not blank: the background with axes, labels and a line per curve in its colour.
    assert curves.std() > 5.0
    for _, series in module.CURVE_PANELS:
        for _, _, colour in series:
            assert (np.abs(curves.astype(int) - np.array(colour)).max(axis=-1) < 30).sum() > 200, colour
    assert summary["side_view_s"] > 0.0


def test_two_views_solve_the_walk_far_better_than_one_and_keep_its_figures(demo, installed_extension, tmp_path, capsys):
    """``demo --views 2`` (issue 23): a second camera 90 degrees round, both views drawn and tracked,
    the first view solved alone and then both together, the figures side by side."""
    _, one = demo
    cli = importlib.import_module(installed_extension + ".addon.cli")
    assert cli.main(["demo", "--views", "2", "--frames", str(FRAMES), "--output", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    summary = json.loads((tmp_path / "report.json").read_text())["summary"]
    print(f"\ndemo --views 2 on {FRAMES} frames: {summary}")
    assert "demo --views 2: mean joint error" in printed and "placed: the solve is given the camera" in printed
    # The first view alone is the one-view demo: the same lines, tracks and solve, the same figures.
    for key in ("mpjpe_mm", "depth_error_mm", "reprojection_rms_px", "foot_slide_mm"):
        assert summary["one_view"][key] == pytest.approx(one[key], rel=1e-6), key
    # Measured 11.0 mm against 53.3 mm alone, 6.0 mm along the first camera's line of sight against
    # 50.1, each view's lines 2.2 / 2.1 px (Blender 5.2); guards with a margin.
    assert summary["views"] == 2 and summary["second_camera"]["pose"].startswith("placed")
    assert summary["mpjpe_mm"] <= 25.0 and summary["mpjpe_mm"] <= 0.5 * one["mpjpe_mm"], summary
    assert set(summary["lines_rms_px_by_view"]) == {"Video Camera", "Second Camera"}
    assert max(summary["lines_rms_px_by_view"].values()) <= 4.0 and summary["second_view_tracking_median_px"] <= 1.5, summary
    assert summary["foot_slide_mm"] < summary["one_view"]["foot_slide_mm"], summary
    video = cv2.VideoCapture(str(tmp_path / "input_view2.mp4"))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == FRAMES
    video.release()


@pytest.fixture(scope="module")
def full_demo(installed_extension, tmp_path_factory):
    """``make demo`` itself: the 72 frames its figures in the README are of."""
    out = tmp_path_factory.mktemp("full-demo")
    summary = importlib.import_module(installed_extension + ".addon.demo").run_demo(str(out))
    print(f"\ndemo on its 72 frames: {summary}")
    return out, summary


def test_the_demos_planted_feet_stay_put_and_its_doubt_follows_the_worst_joint(full_demo):
    """Issue 24 items 5 and 3 on ``make demo``'s 72 frames: a planted foot slides at most 5 mm a
    frame (31 before the foot lock), reported per frame; the doubt's correlation with each frame's
    worst joint (0.62 on 5.2, 0.53 on 4.5, where the render and so the tracks differ; the issue's
    target 0.6) stays well above the residual's (0.12 / 0.11): the margins are for the software
    renderer's tracks, not for the figure."""
    out, summary = full_demo
    frames = json.loads((out / "report.json").read_text())["frames"]
    assert summary["frames"] == len(frames) == 72
    slides = [f["foot_slide_mm"] for f in frames]
    assert slides[0] is None and sum(s is not None for s in slides) >= 36, "a planted foot on most frames"
    assert summary["foot_slide_mm"] <= 5.0, summary
    doubt, residual = summary["doubt_px_worst_joint_r"], summary["reprojection_rms_px_worst_joint_r"]
    assert doubt >= 0.4 and doubt >= residual + 0.25, summary
