"""Kernel sources of the spring-mass physics, installed as ``physflow.kernels``.

``reference`` is a NumPy implementation of exactly the same equations, used by the tests as
the ground truth for every backend; ``warp`` and ``taichi`` hold the accelerated kernels with
the same function names and argument order.
"""
