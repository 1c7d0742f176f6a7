"""One module per kernels/<stage>.cl: the launch functions of its kernels, which take the Model,
the Params and the State and bind their fields to the kernel's parameters by name (see
:mod:`clsway.backend`), plus whatever host-side planning the stage needs.

Physics stages, in the order a step runs them (docs/method.md, "One step"): :mod:`.noise`,
:mod:`.wind`, :mod:`.collide`, :mod:`.lattice`, :mod:`.branches`, :mod:`.leaves`. Build-time and
tools: :mod:`.forest` (rest poses in world space), :mod:`.bench` (memory bandwidth),
:mod:`.foliage` (the renderer's leaves of a frame).

Each module's ``LAUNCH_ARGS`` declares the kernel arguments that are given per launch rather
than read from the Model, State or Params (name -> Field or Scalar, per kernel).
"""
