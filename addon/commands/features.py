"""``features export|import SCENE.blend [--armature A] --file F.json [--output OUT.blend]``."""
from .. import files
from ._scene import check_output, choose_armature, open_scene, read_feature_file, save_scene, say


def run(args):
    if args.action == "export":
        check_output(args.file, "--file", keep=[("input scene", args.scene)])
    elif args.output:
        check_output(args.output, keep=[("input scene", args.scene), ("--file", args.file)])
    bpy = open_scene(args.scene)
    from .. import ops_features

    armature = choose_armature(bpy, args.armature)
    if args.action == "export":
        files.write_text(args.file, ops_features.export_features(bpy.context, armature), "the feature file")
        say(f"features: exported {len(armature.vas.features)} features to {args.file}")
        return 0
    text = read_feature_file(args.file)
    count, note = ops_features.import_features(bpy.context, armature, text)
    save_scene(bpy, args.output)
    say(f"features: imported {count} features{note}")
    return 0
