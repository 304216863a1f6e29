"""``demo [--output DIR] [--frames N] [--leave-doubted-out]``: film the sample walker, solve it back, render the result."""
from ._scene import ensure_registered


def run(args):
    ensure_registered()
    from ..demo import run_demo

    run_demo(args.output, frames=args.frames, leave_doubted_out=args.leave_doubted_out)
    return 0
