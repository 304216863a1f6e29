"""``demo [--output DIR] [--frames N] [--leave-doubted-out]``: film the sample walker, solve it back,
render the result; ``demo --footage [--range A-B] [--height M] [--focal-px F]``: the real walk."""
from ._scene import ensure_registered


def run(args):
    ensure_registered()
    if args.footage:
        from ..demo_footage import run_footage_demo

        run_footage_demo(args.output or "output/demo-footage", frames=args.range, height_m=args.height,
                         focal_px=args.focal_px)
        return 0
    from ..demo import run_demo

    run_demo(args.output or "output/demo", frames=args.frames, leave_doubted_out=args.leave_doubted_out)
    return 0
