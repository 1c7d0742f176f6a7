"""NumPy twins of the OpenCL kernels: same inputs, same outputs, one module per stage.

They are the specification the kernels are tested against, never the hot path.
"""
