"""A long operator's progress in the status bar: a bar, what is running, and Esc to cancel.

Blender draws the status bar from ``STATUSBAR_HT_header``; ``WorkSpace.status_text_set`` takes a
draw function in place of that header's own until it is given None. Without a workspace (a script
run without a window) there is no status bar and nothing is drawn.
"""


def show(context, text, done):
    """Show ``text`` and a bar at ``done`` (0..1) with the Esc hint."""
    workspace = context.workspace
    if workspace is None:
        return

    def draw(header, _context):
        row = header.layout.row(align=True)
        bar = row.row()
        bar.ui_units_x = 14
        bar.progress(factor=min(max(float(done), 0.0), 1.0), type='BAR', text=text)
        row.separator()
        row.label(text="Cancel", icon='EVENT_ESC')

    workspace.status_text_set(draw)


def clear(context):
    """Give the status bar back to Blender."""
    if context.workspace is not None:
        context.workspace.status_text_set(None)
