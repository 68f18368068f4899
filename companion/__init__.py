"""IBVS companion: image-moment features and the virtual-spring controller (pure core)."""
