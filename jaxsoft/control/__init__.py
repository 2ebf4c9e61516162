"""Task-space control of soft arms: the hybrid servo of Algorithm 3 (``servo``), the servo
laws it runs by name (``laws``: one module per law, and the registry), and each robot's
settings and gains (``gains``: from the robot's file or a gains file)."""
