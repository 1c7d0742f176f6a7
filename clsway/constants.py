"""Constants that Python and the OpenCL kernels share, defined once here. They reach every kernel
as ``-D`` defines (:func:`kernel_defines`), so a kernel and its NumPy reference cannot drift."""
from __future__ import annotations

# Wind forces are summed in fixed point, steps of 1 / FORCE_QUANTUM m/s^2, so that the order in
# which atomics filled the collision cells cannot change a bit of F_big.
FORCE_QUANTUM = 65536.0
# The noise filters' stationary start is drawn from the top STATE_RANK eigenvectors of their
# state covariance (over 99.999% of its variance for every beta we support).
STATE_RANK = 4
# Lattice neighbours per particle (6 face, 12 edge, 8 body diagonal); gust grid corners per
# particle (trilinear); bones per skinned branch vertex.
NEIGHBOR_COUNT = 26
# The lattice (and the wind gather) steps blocks of this many consecutive particles of a tree per
# work-item, as the lanes of float8 (or float16, where the CPU's compiler has 512-bit vectors)
# vectors, on a CPU; 1 (a particle a work-item) on a GPU: the
# backend's choice, made when it is created (Backend.lattice_lanes: LATTICE_LANE_CHOICES). A block's neighbour slot
# whose indices do not run on with the lanes is marked LATTICE_BLOCK_GATHER (a neighbour that runs
# on is never below 0).
LATTICE_LANES = 8
LATTICE_LANE_CHOICES = (1, 8, 16)
LATTICE_BLOCK_GATHER = -1
# Below this fraction of its rest length a lattice link stiffens no further: the paper's law
# (1 - d) / d would reach k_link / d^2, past the explicit step's bound for d under 0.75 (a storm
# squeezes links to 0.01-0.1); the push goes on linearly at 1 / LINK_FIRM^2 of k_link (1.56 x).
LINK_FIRM = 0.8
# noise_advance steps this many consecutive elements of a bank per work-item (float8 lanes).
NOISE_LANES = 8
# leaves_integrate steps this many consecutive leaves of one topology per work-item (float8 lanes).
LEAF_LANES = 8
# ... when a leaf has at most this many vertices (its lanes live in private arrays).
LEAF_LANE_VERTICES = 16
GUST_CORNERS = 8
SKIN_BONES = 4
# The leaf strain limiter stops once no edge is beyond its limit by more than this fraction of
# its rest length.
LIMIT_TOLERANCE = 0.001
# Contacts push a little past the surface, so that a resolved contact does not read as one again
# by a rounding (m); pushes of a bone are summed in fixed point, steps of 1 / CONTACT_QUANTUM m.
CONTACT_MARGIN = 0.001
CONTACT_QUANTUM = 1048576.0
# A leaf in contact moves as a whole, in up to CONTACT_ROUNDS rounds (one per capsule); how far
# is bisected in CONTACT_BISECTIONS steps (to 2 r / 2^steps).
CONTACT_ROUNDS = 4
CONTACT_BISECTIONS = 16
# The least turn that takes a whole leaf out of a capsule is looked for at CONTACT_TURN_SAMPLES
# angles up to 90 degrees, then bisected.
CONTACT_TURN_SAMPLES = 16
# Each tree's wind push (the sum of |F_big| over its voxel particles) is summed by 32-bit integer
# atomics in steps of 1 / TREE_PUSH_QUANTUM m/s^2 (a tree in the corridor's road: about 3.5e5).
TREE_PUSH_QUANTUM = 16.0
# The gather rounds a tree's push per this many consecutive particles of a lattice block (both
# halves of a 16-lane block, so that 8 lanes and 16 push alike; a particle a work-item rounds each).
TREE_PUSH_LANES = 8
# The per-frame health check reads its field in blocks of WATCH_BLOCK rows (one work-item each).
WATCH_BLOCK = 1024
# Philox keys (second word) of the random streams: noise steps, the noise's stationary start,
# wind births. Different keys keep the streams apart for the same seed.
NOISE_KEY = 0x6E6F6973   # "nois"
NOISE_INIT_KEY = 0x696E6974  # "init"
WIND_KEY = 0x77696E64    # "wind"


_KERNEL_TYPES = {"FORCE_QUANTUM": "float", "STATE_RANK": "int", "NEIGHBOR_COUNT": "int", "LATTICE_LANES": "int",
                 "NOISE_LANES": "int", "LEAF_LANES": "int", "LEAF_LANE_VERTICES": "int", "LATTICE_BLOCK_GATHER": "int", "LINK_FIRM": "float", "GUST_CORNERS": "int", "SKIN_BONES": "int", "NOISE_KEY": "uint", "NOISE_INIT_KEY": "uint",
                 "WIND_KEY": "uint", "LIMIT_TOLERANCE": "float",
                 "CONTACT_MARGIN": "float", "CONTACT_QUANTUM": "float", "TREE_PUSH_QUANTUM": "float", "TREE_PUSH_LANES": "int", "CONTACT_ROUNDS": "int", "CONTACT_BISECTIONS": "int",
                 "CONTACT_TURN_SAMPLES": "int",
                 "WATCH_BLOCK": "int"}


def _literal(value, ctype: str) -> str:
    if ctype == "float":
        return float(value).hex() + "f"  # exact: a hex float literal is the same bits in C and Python
    if ctype == "uint":
        return f"0x{int(value):08X}u"
    return str(int(value))


def kernel_defines(**overrides) -> tuple[str, ...]:
    """``NAME=value`` for every constant above (or its value in ``overrides``: LATTICE_LANES is the
    backend's choice, Backend.lattice_lanes), in one fixed order (part of the program cache key)."""
    return tuple(f"{name}={_literal(overrides.get(name, globals()[name]), ctype)}" for name, ctype in _KERNEL_TYPES.items())
