"""``demo [--output DIR] [--frames N] [--views 1|2 [--calibrate]] [--leave-doubted-out]``: film the sample walker (from
a second camera too with ``--views 2``), solve it back, render the result; ``demo --footage [--range A-B]
[--height M] [--focal-px F]``: the real walk."""
from ..errors import UserError
from ._scene import ensure_registered


def run(args):
    ensure_registered()
    if args.footage:
        if args.views != 1 or args.calibrate:
            raise UserError("--views and --calibrate are for the synthetic demo: the footage demo has one video. Leave out "
                            "--footage or them")
        from ..demo_footage import run_footage_demo

        run_footage_demo(args.output or "output/demo-footage", frames=args.range, height_m=args.height,
                         focal_px=args.focal_px)
        return 0
    from ..demo import run_demo

    run_demo(args.output or "output/demo", frames=args.frames, leave_doubted_out=args.leave_doubted_out, views=args.views,
             calibrate=args.calibrate)
    return 0
