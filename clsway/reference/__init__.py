"""NumPy twins of the OpenCL kernels, one module per kernels/<stage>.cl: each function has the
kernel's name and exactly its parameters (``count`` first, then the kernel's, by name, in order)
and writes its outputs in place, so that :class:`clsway.backend.NumpyBackend` runs a stage, or a
whole step, with them. Arrays come in their declared shapes (clsway/model.py).

They are the specification the kernels are tested against, never the hot path; they are
vectorised NumPy where the kernel is a per-element loop, so that ``clsway bench`` compares the
kernels with the best plain NumPy a user would write.
"""
