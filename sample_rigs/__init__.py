"""Sample rigs and the procedural walk.

``humanoid`` (the walker's skeleton and body as data), ``body`` (its mesh as arrays), ``walk`` (the
gait) and ``maps`` (bone-name maps to other rigs) need only NumPy; ``build`` puts them into Blender.
"""
