"""``features export|import|import-keypoints SCENE.blend --armature A --file F [--output OUT.blend] [--append]``."""
import sys

from .. import files
from ._scene import find_object, open_checked, read_feature_file, save_scene


def run(args):
    if args.action == "export":
        bpy = open_checked(args.scene, [("--file", args.file)])
    else:
        bpy = open_checked(args.scene, [("--output", args.output)], [("--file", args.file)])
    from .. import ops_features

    armature = find_object(bpy, args.armature, 'ARMATURE')
    if args.action == "export":
        files.write_text(args.file, ops_features.export_features(bpy.context, armature), "the feature file")
        print(f"features: exported {len(armature.vas.features)} features to {args.file}", file=sys.stderr)
        return 0
    if args.action == "import-keypoints":
        from .. import ops_keypoints

        count, note = ops_keypoints.import_keypoints(armature, args.file, args.first_frame, replace=not args.append)
        save_scene(bpy, args.output)
        print(f"features: imported {count} joint lines{note}", file=sys.stderr)
        return 0
    text = read_feature_file(args.file)
    count, note = ops_features.import_features(bpy.context, armature, text, 'APPEND' if args.append else 'REPLACE')
    save_scene(bpy, args.output)
    print(f"features: imported {count} features{note}", file=sys.stderr)
    return 0
