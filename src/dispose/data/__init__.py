"""Layer 1: skeletons, the common frame structure, dataset readers and synthetic scenes."""
