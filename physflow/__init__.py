"""physflow: physics-centred robot manipulation from 3D object flow.

Heavy optional dependencies (sapien, mani_skill, taichi, newton, casadi, open3d, viser) are
imported only by the modules that need them, never by ``import physflow``.
"""

__version__ = "0.1.0"
