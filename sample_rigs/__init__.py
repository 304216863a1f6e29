"""Sample rigs and the procedural walk.

``humanoid`` (the walker's skeleton and body as data), ``body`` (its mesh as arrays), ``walk`` (the
gait) and ``maps`` (bone-name maps to other rigs) need only NumPy and never import the add-on;
``addon.sample_rig`` puts them into Blender.
"""
