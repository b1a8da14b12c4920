"""The Drake LeafSystems of the loops: camera, feature extraction, controller, free camera, SCARA
(plant, head kinematics, robot controller), supervisor, rendered head and target models.

Each system's docstring shows its ports (Drake's ``pydrake_system`` block); the scalar-convertible
ones are templates (``Name_[T]`` for T in float, AutoDiffXd) with ``Name = Name_[None]``.
"""
