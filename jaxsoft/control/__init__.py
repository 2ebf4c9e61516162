"""Task-space control of soft arms: the hybrid servo of Algorithm 3 and its gains."""
