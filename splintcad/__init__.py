"""splintcad: turn a 3D limb scan into a print-ready lattice splint."""
__version__ = "0.1.0"
