"""Sample rigs and the procedural walk.

``humanoid`` (the walker's skeleton and body as data), ``body`` (its mesh as arrays), ``walk`` (the
gait), ``maps`` (bone-name maps to other rigs) and ``body_roles`` (which bone of any rig plays which
part of the body; ``body_rig``, ``body_names`` and ``body_chains`` beside it) need only NumPy and
never import the add-on; ``addon.sample_rig`` puts them into Blender.
"""
