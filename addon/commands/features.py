"""``features export|import|import-keypoints SCENE.blend [--armature A] --file F [--output OUT.blend] [--append]``."""
from .. import files
from ._scene import choose_armature, open_checked, read_feature_file, save_scene, say


def run(args):
    if args.action == "export":
        bpy = open_checked(args.scene, [("--file", args.file)])
    else:
        bpy = open_checked(args.scene, [("--output", args.output)], [("--file", args.file)])
    from .. import ops_features

    armature = choose_armature(bpy, args.armature)
    if args.action == "export":
        files.write_text(args.file, ops_features.export_features(bpy.context, armature), "the feature file")
        say(f"features: exported {len(armature.vas.features)} features to {args.file}")
        return 0
    if args.action == "import-keypoints":
        from .. import ops_keypoints

        count, note = ops_keypoints.import_keypoints(armature, args.file, args.first_frame, replace=not args.append)
        save_scene(bpy, args.output)
        say(f"features: imported {count} joint lines{note}")
        return 0
    text = read_feature_file(args.file)
    count, note = ops_features.import_features(bpy.context, armature, text, 'APPEND' if args.append else 'REPLACE')
    save_scene(bpy, args.output)
    say(f"features: imported {count} features{note}")
    return 0
