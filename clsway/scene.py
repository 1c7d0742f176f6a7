"""Scenes: a TOML file or the same structure built in Python, validated into dataclasses.

Every key is declared once, here, with its type, default, unit and meaning; the loader, the
validator and the README's key reference (``reference_markdown``) all read that declaration.
Errors name the file, the key path and the problem, e.g.
``scenes/a.toml: trees.height: must be > 0, got -1``, and carry the key path (``SceneError.key``,
``("trees", "height")``) for a program to point at.
"""
from __future__ import annotations

import copy
import dataclasses
import difflib
import hashlib
import json
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

from . import frames as _frames
from .errors import SceneError, key_text
from .path import WindPath


def key(default, unit: str, doc: str, check=None, choices=None):
    """Declare a scene key: default, unit ('' if none), one-line meaning and an optional
    check(value) -> problem-or-None."""
    meta = {"unit": unit, "doc": doc, "check": check, "choices": choices}
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: copy.deepcopy(default), metadata=meta)
    return field(default=default, metadata=meta)


def positive(v):
    return None if v > 0 else f"must be > 0, got {v!r}"


def non_negative(v):
    return None if v >= 0 else f"must be >= 0, got {v!r}"


def at_least(n):
    def check(v):
        values = v if isinstance(v, tuple) else (v,)
        return None if all(x >= n for x in values) else f"must be >= {n}, got {_show(v)}"
    return check


def positive_up_to(hi):
    def check(v):
        return positive(v) or (None if v <= hi else f"must be <= {hi:g}, got {v!r}")
    return check


def non_negative_up_to(hi):
    def check(v):
        values = v if isinstance(v, tuple) else (v,)
        if not all(x >= 0 for x in values):
            return f"must be >= 0, got {_show(v)}"
        return None if all(x <= hi for x in values) else f"must be <= {hi:g}, got {_show(v)}"
    return check


def at_least_up_to(n, hi):
    def check(v):
        values = v if isinstance(v, tuple) else (v,)
        return at_least(n)(v) or (None if all(x <= hi for x in values) else f"must be <= {hi:g}, got {_show(v)}")
    return check


def in_range(lo, hi):
    def check(v):
        return None if lo <= v <= hi else f"must be in [{lo}, {hi}], got {v!r}"
    return check


def frequency_band(v):
    if not all(x > 0 for x in v):
        return f"must be > 0, got {_show(v)}"
    return None if v[0] < v[1] <= 50.0 else f"must be [low, high] with low < high <= 50, got {_show(v)}"


def frame_range(v):
    try:
        _frames.parse_frames(v)
    except ValueError as exc:
        return str(exc)
    return None


def _show(v):
    return json.dumps(list(v)) if isinstance(v, tuple) else repr(v)


@dataclass
class SceneInfo:
    name: str = key("untitled", "", "Name written into caches and EXR headers.")
    seed: int = key(0, "", "Master seed; every random stream (trees, placement, noise, wind) derives from it.")
    fidelity: str = key("improved", "", "`improved` applies the fixes of docs/method.md (\"Departures\") for the artifacts the paper reports; `paper` switches them off.",
                        choices=("improved", "paper"))


@dataclass
class TimeSpec:
    fps: float = key(24.0, "1/s", "Frames per second of the output.", positive_up_to(1000.0))
    substeps: int = key(3, "", "Simulation steps per frame (3 at 24 fps: 72 Hz, where the voxel lattice's fastest mode runs at omega dt = 1.15 of the explicit limit 2; docs/method.md, \"Time step\").", at_least_up_to(1, 1000))
    frames: str = key("1-48", "frame range", "Default frames to simulate (`A`, `A-B`, `A-BxS`, comma lists).", frame_range)
    preroll: float = key(1.0, "s", "Simulated before the first frame (from frame 0), so that frame 1 is already swaying.", non_negative_up_to(3600.0))
    wind_in: float = key(2.0, "s", "Improved fidelity, scenes with a wind: simulated first, unseen, with the voxel particles' and bone tips' damping raised 4x (about critical for the tree's sway), so that the crowns a wind crosses reach their bent mean without swinging; then the `settle` and the preroll. From rest, the crossed trees' leaves moved 3.6x their steady speed at frame 1 of the wind corridor. 0: none.", non_negative_up_to(60.0))
    settle: float = key(1.0, "s", "Improved fidelity: the least time the trees move before frame 1. The simulation starts in equilibrium with the forcing of the moment (voxel particles, bones and leaves; see `lattice.settle_iterations`), then moves this long before frame 1; when `preroll` is shorter, the rest is simulated before it, unseen. 0: from the equilibrium straight into the preroll.", non_negative_up_to(60.0))


@dataclass
class TreeSpec:
    name: str = key("", "", "Species name (default: the preset's name or the OBJ's file name).")
    preset: str = key("broadleaf", "", "Procedural species (Weber & Penn 1995): `broadleaf` or `conifer`. Ignored when `obj` is set.",
                      choices=("broadleaf", "conifer"))
    obj: str = key("", "path", "A user mesh (OBJ) instead of a preset; relative to the scene file. Leaves and branches are told apart by material or group name.")
    leaf_names: tuple[str, ...] = key(["leaf", "leaves", "foliage", "needle"], "",
                                      "OBJ: a face is a leaf when its material or group name contains one of these (case-insensitive).")
    seed: int = key(0, "", "Species seed, mixed with `scene.seed`; each variant adds 1.")
    variants: int = key(1, "", "Distinct generated templates of this species that the forest draws from.", at_least_up_to(1, 64))
    weight: float = key(1.0, "", "Relative share of this species in the forest.", positive)
    height: float | None = key(None, "m", "Tree height (default: the preset's, 12 m broadleaf, 14 m conifer).", positive_up_to(200.0))
    leaf_length: float | None = key(None, "m", "Leaf length (default: the preset's, 0.12 m broadleaf, 0.14 m conifer).", positive_up_to(5.0))
    leaf_grid: tuple[int, int] = key([3, 4], "vertices", "Leaf mass-spring grid `[nu, nv]`: across, and along from the petiole row.", at_least_up_to(2, 16))


@dataclass
class ForestSpec:
    count: int = key(1, "trees", "Number of trees.", at_least_up_to(1, 100000))
    area: tuple[float, float] = key([0.0, 0.0], "m", "Placement area `[x, z]`, centred on the origin.", non_negative_up_to(1e5))
    min_spacing: float = key(6.0, "m", "Smallest distance between two trunks (Poisson-disk radius).", positive_up_to(1e4))
    scale_variation: float = key(0.15, "", "Each tree's scale is drawn from 1 ± this.", in_range(0.0, 0.9))
    random_yaw: bool = key(True, "", "Turn each tree by a random angle about Y.")
    positions: tuple[tuple[float, float], ...] = key([], "m", "Trunk positions `[[x, z], ...]`, one per tree, instead of Poisson-disk placement in `area` (empty: placed at random).",
                                                     lambda v: None if all(abs(x) <= 1e5 for p in v for x in p) else "coordinates must be within 100 km of the origin")


@dataclass
class LatticeSpec:
    voxel_size: float | None = key(None, "m", "Voxel edge h (default: the median leaf length of the tree).", positive_up_to(10.0))
    shell: int = key(1, "voxels", "Empty voxels kept around the occupied ones.", at_least(0))
    fill: int = key(0, "voxels", "Radius of the closing that fills the crown's inside with particles (gaps up to twice this are filled), so that inner particles, and the leaves on them, are calmer than outer ones (paper §3.2); 0: only voxels holding geometry.", at_least(0))
    k_link: float = key(400.0, "1/s^2", "Stiffness of the inter-particle force Pf_m (per unit mass, small strain); bounded by the time step.", positive)
    k_tether: float = key(10.0, "1/s^2", "Pull of every particle towards its rest position; sets the sway period (about 2 s at 10). Improved fidelity only (`paper`: 0).", non_negative)
    damping: float = key(1.5, "1/s", "Velocity damping of the voxel particles.", non_negative)
    settle_iterations: int = key(60, "", "Improved fidelity: iterations that bring the voxel particles to equilibrium with the forcing of the moment before the first step (the lattice's own motion under that forcing, held, damped critically for its slowest mode, at a step within the links' stiffness: it settles whatever the forcing; each costs about one lattice step; 60 leave a median particle 1/9 of its displacement from the equilibrium, 120 1/130). 0: start at rest.", at_least_up_to(0, 10000))


@dataclass
class LeafSpec:
    stiffness: float = key(4000.0, "1/s^2", "Leaf spring stiffness scale k0: a spring's k = k0 (k_tip + (k_petiole - k_tip) w).", positive_up_to(1e7))
    damping: float = key(20.0, "1/s", "Leaf damper scale D0: a spring's D = D0 (d_tip + (d_petiole - d_tip) w).", non_negative_up_to(1e5))
    k_petiole: float = key(1.0, "", "Relative spring stiffness at the petiole row (paper: 0.01-1).", positive_up_to(100.0))
    k_tip: float = key(0.01, "", "Relative spring stiffness at the tip row; falls linearly from the petiole.", positive_up_to(100.0))
    d_petiole: float = key(1.0, "", "Relative damper coefficient at the petiole row (paper: 0.01-1).", non_negative_up_to(100.0))
    d_tip: float = key(0.01, "", "Relative damper coefficient at the tip row.", non_negative_up_to(100.0))
    r_min: float = key(0.25, "voxel edges", "F = a_vp / R with R clamped below at r_min (the paper tears leaves at small R). Improved fidelity only (`paper`: F = 0 at R = 0).", positive)
    tie: float = key(2.0, "", "Petiole-to-twig tie stiffness, in units of the petiole springs' (the stiffest spring). Improved fidelity only (`paper`: no tie).", positive_up_to(100.0))
    strain_limit: float = key(0.03, "", "Largest stretch or compression of a leaf triangle edge, relative to its rest length, after every leaf substep (a position-based limiter; bending and twisting stay free). Improved fidelity only; 0: off.", in_range(0.0, 1.0))
    limit_iterations: int = key(128, "", "Most Gauss-Seidel passes of the strain limiter per leaf and substep; it stops as soon as a pass finds every edge within the limit (most leaves: one pass; a leaf the wind's flutter throws may need over 32: at 32 the corridor's worst edge reached 31% strain, at 128 under 7%).", at_least_up_to(1, 1024))
    petiole_slack: float = key(0.0, "m", "Largest distance of a petiole-row vertex from where its twig carries it, after every leaf substep (0: the petiole row moves with its twig; a slack s lets the petiole row stretch by up to 2 s over its edge length). Improved fidelity only.", non_negative_up_to(1.0))
    hold: float = key(250.0, "1/s^2", "Pull of every leaf vertex off the petiole row towards where its twig carries its rest position: the petiole's stiffness against bending and twisting, which the springs (they keep the leaf's shape, not its angle) do not give; a leaf swings about its rest pose at about sqrt(hold) / 2 pi Hz (2.5 Hz at 250). Improved fidelity only; 0: none (a leaf turns freely about its petiole row).", non_negative_up_to(1e5))
    flutter: float = key(3.0, "", "Flutter of the leaves the wind hits: each takes a flap and a twist along its normal, each g |F_big| / (1 + g |F_big| / `flutter_max`) with g this and |F_big| the wind's push on its voxel particle (which grows as the square of the wind's speed), times its own sample of a random signal in `flutter_band` (unit RMS). Improved fidelity with a wind only; 0: none.", non_negative_up_to(1000.0))
    flutter_max: float = key(40.0, "m/s^2", "Soft ceiling of the flutter's acceleration: the push is spread over the road's cross-section as its wind particles are (a leaf in the road's core takes 30 times the median's), and leaves in a strong wind streamline instead of thrashing harder.", positive_up_to(1e5))
    flutter_crown: float = key(6.0, "", "Every leaf of a crown the wind reaches adds this x its crown's mean push (|F_big| over all its voxel particles) to its own: the air the wind stirs through a crown moves its sheltered leaves too (the wind's particles hit only part of a crown: about 40% of a corridor road tree's leaves). 6 with `flutter_max` 40: the median leaf of the corridor's road trees moves 0.32 px a frame at 1280x720 (0.07 with none), its RMS speed 0.67 m/s. 0: only the leaf's own particle.", non_negative_up_to(1000.0))
    flutter_band: tuple[float, float] = key([1.0, 6.0], "Hz", "Frequencies of the flutter signal `[low, high]` (leaves in wind flutter at a few Hz).", frequency_band)


@dataclass
class BoneSpec:
    return_rate: float = key(3.0, "1/s", "Spring of every bone tip (end effector) towards its rest position moved by its voxel particle's displacement: the tree deforms with its box (paper Fig. 10) and returns to rest with it. Improved fidelity only (`paper`: 0).", non_negative)
    damping: float = key(2.0, "1/s", "Velocity damping of the bone tips (end effectors).", non_negative)
    root_height: float = key(1.0, "m", "The trunk is rooted: a branch vertex this far above its tree's base or lower follows the skinned bones only by 1 - smoothstep(0, root_height, height), so the ground ring stays put and the trunk bends from it like a clamped beam (the first bone's tilt had moved the ring at the ground by up to 1.3 cm). Improved fidelity only; 0: every vertex fully skinned.", non_negative_up_to(100.0))


@dataclass
class ContactSpec:
    enabled: bool = key(True, "", "Improved fidelity: every frame, leaves are moved out of the branch capsules of their own and of neighbouring trees (each leaf as a whole), and intersecting branches of neighbouring trees are pushed apart (each half the depth; the leaves on a pushed bone move with it). Resolved on what the frame shows, never fed back into the motion (docs/method.md, \"Contacts\"). `paper`: off.")
    cell_size: float | None = key(None, "m", "Edge of the forest-wide grid the branch capsules are sorted into (default: the 90th percentile of a capsule's length plus its diameter).", positive_up_to(100.0))


@dataclass
class NoiseSpec:
    beta: float = key(2.5, "", "Exponent of the 1/f^β noise driving every voxel particle (paper: 2.5).", in_range(0.0, 4.0))
    amplitude: float = key(4.0, "m/s^2", "Standard deviation of the noise force per unit mass, per axis (4: leaves move ~1.5 cm RMS).", non_negative)
    gust_amplitude: float = key(0.0, "m/s^2", "Standard deviation of a second, spatially correlated noise force: 1/f^β signals on a coarse grid per tree, interpolated to the particles, so that whole branches sway together (0: none, the paper's independent noise only). Improved fidelity only.", non_negative)
    gust_size: float = key(2.0, "m", "Spacing of the gust grid: the distance over which gust noise is correlated.", positive)
    f_min: float = key(0.02, "Hz", "Lower edge of the 1/f^β band; the spectrum flattens below it (signals stay bounded).", positive)
    f_max: float | None = key(None, "Hz", "Upper edge of the 1/f^β band (default: 0.2 x the noise's sample rate, `noise.rate`: 4.8 Hz at the defaults, 14.4 Hz in paper fidelity; at most its Nyquist frequency).", positive)
    rate: float | None = key(None, "Hz", "Improved fidelity: how often the noise is sampled; the voxel particles interpolate linearly between the last two samples, so the filters run once every step rate / rate steps. Must divide the step rate (time.fps x time.substeps). Default: 2 x time.fps (48 Hz at 24 fps) where that divides the step rate (an even number of substeps), else time.fps (24 Hz at the default 3 substeps). Paper fidelity: always the step rate (the paper's noise every step).", positive)


def _angle(v):
    return None if 0 <= v < 90 else f"must be in [0, 90) degrees, got {v!r}"


@dataclass
class WindStageSpec:
    births: int = key(200, "particles", "Stage 1: particles born at the path's start every frame. Later stages: children that each particle of the previous stage splits off, once, when it reaches `split_age`.", at_least_up_to(1, 100000))
    split_age: float = key(0.5, "s", "Later stages: the parent's age at the split (below the parent stage's `lifetime`). Ignored for stage 1.", positive_up_to(600.0))
    cone: float = key(5.0, "deg", "Half-angle of each particle's random turn: stage 1 from the path's tangent, later stages from the parent's direction.", _angle)
    decay: float = key(0.0, "m/s^2", "Linear loss of speed per second of age; a particle whose speed reaches 0 dies.", non_negative)
    lifetime: float = key(4.0, "s", "Age at which a particle of this stage dies.", positive_up_to(600.0))


def _paper_stages():
    return [WindStageSpec(births=200, cone=3.0, lifetime=5.0),
            WindStageSpec(births=2, split_age=0.5, cone=12.0, lifetime=2.5),
            WindStageSpec(births=1, split_age=0.5, cone=20.0, decay=1.0, lifetime=2.0)]


def _points(v):
    # point count and length are WindPath's own checks, run by Scene.validate
    return "coordinates must be within 100 km of the origin" if any(abs(x) > 1e5 for p in v for x in p) else None


@dataclass
class WindSpec:
    points: tuple[tuple[float, float, float], ...] = key([], "m", "Control points of the wind path `[[x, y, z], ...]`, at least 2; the wind blows from the first to the last. Or give `curve`.", _points)
    curve: str = key("", "path", "A USD file (.usda, .usdc, .usd) whose curve is the wind path, drawn in a DCC, instead of `points`; relative to the scene file. BasisCurves (linear, or cubic bezier, bspline, catmullRom) or NurbsCurves, with the prim's transform, the stage's metersPerUnit (it must be authored) and upAxis applied; fitted with control points until our spline is within 2 cm of it (`clsway info` says how close). The cache's hash follows the points, not the file's name.")
    prim: str = key("", "", "With `curve`: the curve prim to read (e.g. `/root/road/road`), where the file holds several.")
    kind: str = key("catmull-rom", "", "Curve through the points: centripetal Catmull-Rom, or straight segments.",
                    choices=("catmull-rom", "linear"))
    speed: float = key(6.0, "m/s", "Speed v0 of a stage-1 particle at birth (paper: 0.25 scene units a frame).", positive_up_to(500.0))
    speed_jitter: float = key(1.0, "m/s", "Random addition to the birth speed, uniform in [0, this].", non_negative_up_to(500.0))
    width: float = key(1.0, "m", "Diameter of the disc, across the path's start, over which stage-1 particles are born (0: the paper's point source). Improved fidelity only.", non_negative)
    radius: float = key(0.4, "m", "Wind particle radius: it hits a voxel particle (radius half a voxel edge) when their centres are closer than the sum of the radii.", positive)
    coupling: float = key(0.05, "1/s", "Coupling c of eq. 5 (docs/method.md): a hit changes the voxel particle's velocity by c dt (v_wind - v_particle); 0 turns the wind's force off.", non_negative)
    a: float = key(2.0, "", "Eq. 6: the collision space widens the path's x and z extent by extent / a on each side.", positive)
    b: float = key(1.0, "", "Eq. 6: the collision space widens the path's y extent by b x the tallest tree box inside it.", non_negative)
    gust: float = key(0.25, "", "Gusts: each stage-1 particle carries from its birth a gust factor 1 + this x s(t) (children inherit it), s a unit-RMS random signal with the von Karman spectrum of wind turbulence whose strongest gusts come every `gust_period`, and its hits push by the square of it (as drag grows with the square of the wind's speed). The particles keep the wind's speed, so a gust is carried down the path at the wind's speed, as a front (fronts about `speed` x `gust_period` apart; docs/method.md, \"Gusts\"). 0.25 puts the RMS of the push on the road trees about its mean at 0.3-0.6 of the mean (the square law doubles the fluctuation, the crowns' spread averages some of it), as the wind over a canopy does (sigma_u / U 0.4-0.6 at its top). Each wind has its own gusts. Improved fidelity only (`paper`: the paper's steady wind); 0: steady.", in_range(0.0, 0.9))
    gust_period: float = key(10.0, "s", "Period of the strongest gusts (the peak of the gust spectrum's power per octave; the spectrum carries on through the crowns' sway, 0.2-0.6 Hz): gusts over a 13 m canopy come every 5-20 s, as fronts 6-10 canopy heights apart.", positive_up_to(600.0))
    start_frame: int | None = key(None, "frame", "First births at this frame's time (default: none, the wind has always blown: its particles fill the path before the preroll starts).")
    capacity: int = key(0, "particles", "Wind particle pool size; 0: what the emission needs in steady state. Births that find the pool full are dropped and counted in the frame stats.", at_least_up_to(0, 1 << 30))
    stages: list[WindStageSpec] = key(_paper_stages(), "", check=lambda v: None if v else "needs at least one stage, got none", doc="Emission stages, `[[wind.stages]]` tables (default: the paper's three, 200 births a frame, then splits of 2 and 1).")


def _unit_colour(v):
    return None if all(0 <= x <= 1 for x in v) else f"must be 3 values in [0, 1], got {_show(v)}"


def _resolution(v):
    return None if all(8 <= x <= 16384 for x in v) else f"must be [width, height], each in [8, 16384], got {_show(v)}"


AOVS = ("Z", "N", "albedo", "tree", "wind", "vectors", "crypto", "sky", "shadow")


def check_aovs(v):
    bad = [a for a in v if a not in AOVS]
    return f"unknown AOV {bad[0]!r}{_did_you_mean(bad[0], AOVS)}; choose from {', '.join(AOVS)}" if bad else None


@dataclass
class RenderSpec:
    resolution: tuple[int, int] = key([960, 540], "pixels", "Image `[width, height]` (`clsway render --resolution` overrides).", _resolution)
    spp: int = key(32, "samples", "Samples per pixel of the beauty pass (`--spp` overrides).", at_least(1))
    max_depth: int = key(6, "bounces", "Longest light path of the path tracer.", at_least(1))
    rr_depth: int = key(2, "bounces", "Russian roulette from this bounce on: a path goes on with a probability that follows its throughput (unbiased: the mean is unchanged, the noise grows a little). 2 halves the paper shot's beauty time for 1% more noise (docs/method.md); Mitsuba's own default is 5.", at_least(1))
    aovs: tuple[str, ...] = key(list(AOVS), "", "Extra EXR layers: `Z` (camera depth, m), `N` (world normal), `albedo`, `tree` (ID matte: tree index + 1), `wind` (matte of large sway, 0-1, paper Fig. 15), `vectors` (motion vectors `forward.u/v`, `backward.u/v`: pixels to the same surface point at frame f+1 / f-1, +u right, +v up; zeros where that frame is not in the cache), `crypto` (Cryptomatte 1.2: `CryptoObject` per tree, `CryptoMaterial` bark/leaf, `CryptoAsset` per species; 6 ranks, coverage from 16 ID samples a pixel), `sky` (`sky.R/G/B`: the sun and sky behind everything, exposed as the beauty, below the horizon the horizon's sky: the background plate, and the colour distance fades to), `shadow` (`ground.matte`: share of the pixel where the ground is seen, the holdout of a plate; `ground.shadow`: share where it is seen and the forest hides the sun from it).", check_aovs)
    light_groups: bool = key(False, "", "Render the beauty as two light groups, `sun.R/G/B` and `skylight.R/G/B` (the sun's and the sky's light, each with its bounces), whose sum is `R G B`; costs a second beauty render.")
    denoise: bool = key(False, "", "Also write `denoised.R/G/B`: the beauty through Intel Open Image Denoise (CPU), guided by the albedo and normal passes (needs `pip install 'clsway[denoise]'`; previews show it).")
    aov_spp: int = key(4, "samples", "Samples per pixel of the AOV pass (Z, N, albedo, mattes).", at_least(1))
    seed: int = key(0, "", "Mixed into every frame's sampler seed (with `scene.seed`): render a frame again with another value for a second, independent sample of its noise.", at_least_up_to(0, 1 << 30))
    seed_mode: str = key("camera", "", "How the sampler's seed follows the frames. `camera`: a new seed where the camera moves, one seed through each hold, so that a locked-off stretch does not crawl and a frame-to-frame difference shows motion only (bench/visibility.py); `frame`: a new seed every frame (the grain never sticks to the screen); `fixed`: one seed for the whole sequence.", choices=("camera", "frame", "fixed"))
    leaf_copies: int = key(4, "", "Rendered leaves per simulated leaf: copies turned about its petiole and spread around it, each following it (the paper's leaf count reads as a bare spring canopy); 1: the simulated leaves only.", at_least(1))
    leaf_spread: float = key(0.25, "m", "How far the copies of a leaf are spread from it.", non_negative)
    leaf_size: float = key(1.6, "", "Size of every rendered leaf of broadleaf species and OBJ trees (the simulated one and its copies) against the simulated leaf, about its petiole: leaf area grows as its square, the triangle count stays (1.6: the paper's leaf count reads as a summer crown). The simulation, its cache and `--leaves simulated` USD keep the simulated size.", positive_up_to(4.0))
    conifer_leaf_size: float = key(2.5, "", "The same for the sprays of `conifer`-preset species.", positive_up_to(4.0))
    leaf_lod_pixels: float = key(0.0, "pixels", "Level of detail by distance (off by default; paper_forest.toml sets 2: its frame update 21% and beauty 11% faster at 640x360, docs/method.md): where a leaf is shorter than this on screen (try 2), its copies shrink away (the last copy from twice this, each over an octave) and the leaves that remain grow to keep the crown's leaf area; shrunk copies leave the BVH (render/foliage.py). 0: every copy everywhere.", non_negative)
    leaf_color: tuple[float, float, float] = key([0.16, 0.30, 0.07], "linear RGB", "Leaf base colour (broadleaf species and OBJ trees).", _unit_colour)
    conifer_color: tuple[float, float, float] = key([0.055, 0.12, 0.06], "linear RGB", "Needle base colour of `conifer`-preset species: darker and bluer than broadleaf crowns.", _unit_colour)
    leaf_color_variation: float = key(0.15, "", "Spread of leaf colour: each tree's crown shifts in value and hue (lighter and yellower, or darker and bluer) by about this share, and each leaf by about half of it. 0: every leaf its species' colour.", in_range(0.0, 1.0))
    leaf_translucency: float = key(0.45, "", "Share of the light a leaf lets through (diffuse transmission).", in_range(0.0, 1.0))
    underside_color: tuple[float, float, float] = key([0.42, 0.50, 0.30], "linear RGB", "The pale grey-green a leaf's underside is mixed towards: undersides reflect 7-13% of the light against 4.5% for the upper side, so a leaf turned by a gust shows lighter. Every leaf's upper side faces the sky at rest.", _unit_colour)
    underside_mix: float = key(0.6, "", "Share of `underside_color` in a leaf's underside (the rest is the leaf's own colour; the underside is rougher too): 0.6 makes it about 1.5x as light and less saturated. 0: both sides alike.", in_range(0.0, 1.0))
    bark_color: tuple[float, float, float] = key([0.22, 0.16, 0.11], "linear RGB", "Bark colour (its mean).", _unit_colour)
    bark_variation: float = key(1.0, "", "Contrast of the bark's procedural furrows (render/look.py; once around a trunk, 2 m up it). 0: flat `bark_color`.", in_range(0.0, 1.0))
    ground_color: tuple[float, float, float] = key([0.17, 0.20, 0.09], "linear RGB", "Mean albedo of the grass on the ground (a plane at y = 0, 4 km across).", _unit_colour)
    ground_variation: float = key(1.0, "", "Contrast of the ground's procedural meadow (render/look.py): dry patches of 5-60 m and clumps of grass and soil of 2 cm-1 m, in albedo and roughness. 0: a flat diffuse `ground_color`.", in_range(0.0, 1.0))
    sun_elevation: float = key(38.0, "deg", "Sun height above the horizon.", in_range(1.0, 90.0))
    sun_azimuth: float = key(135.0, "deg", "Sun direction about +Y, from +Z towards +X.", in_range(-360.0, 360.0))
    turbidity: float = key(3.0, "", "Haze of the atmosphere (Hosek-Wilkie sky of Mitsuba's `sunsky`): 2 very clear, 3 clear, 6 hazy, up to 10.", in_range(1.0, 10.0))
    sun_scale: float = key(1.0, "", "Multiplier on the physical sun's radiance.", non_negative)
    sky_scale: float = key(1.0, "", "Multiplier on the physical sky's radiance.", non_negative)
    exposure: float | None = key(None, "EV", "The beauty and sky layers are the scene's physical radiance times 2^exposure. Unset: metered per scene, so that an 18% grey ground lit by the sun and sky renders 0.18 (written as `clsway/exposure` in every EXR: divide by 2^that for physical radiance).", in_range(-40.0, 40.0))
    haze_distance: float = key(1500.0, "m", "Previews: distance over which the scene fades to the horizon's sky (aerial perspective, exp(-Z / this), from the `Z` and `sky` layers; docs/method.md has the same recipe for comp). 0: no haze. The EXRs' beauty has none.", non_negative)


@dataclass
class CameraKey:
    frame: float = key(1.0, "frame", "Frame of this key.")
    position: tuple[float, float, float] = key([30.0, 10.0, 30.0], "m", "Camera position.")
    target: tuple[float, float, float] = key([0.0, 5.0, 0.0], "m", "Point the camera looks at.")
    fov: float = key(40.0, "deg", "Horizontal field of view.", in_range(1.0, 170.0))


@dataclass
class CameraSpec:
    fov: float = key(40.0, "deg", "Horizontal field of view of the automatic camera.", in_range(1.0, 170.0))
    azimuth: float = key(35.0, "deg", "Automatic camera: direction it looks from, about +Y from +Z towards +X.", in_range(-360.0, 360.0))
    elevation: float = key(6.0, "deg", "Automatic camera: height angle it looks down from.", in_range(-10.0, 89.0))
    keys: list[CameraKey] = key([], "", "`[[camera.keys]]` keyframes (frame, position, target, fov), interpolated linearly; none given: framed automatically on the forest.")


@dataclass
class LodSpec:
    enabled: bool = key(False, "", "Level of detail for speed (our addition; the paper's §5.2 proposes it for close-ups, docs/method.md \"Level of detail\"): each tree's lattice is built with a coarser voxel edge (2h, 4h, ...) where its full-resolution edge h stays under `pixels` on screen in every frame of `time.frames`, through the scene's camera at `render.resolution`; such trees carry their leaves rigidly with their twigs. The level is fixed for the shot (no level changes, so nothing pops), the output topology never changes, and the camera keys and `render.resolution` join the cache's scene hash.")
    pixels: float = key(1.0, "pixels", "A tree goes one level coarser each time its voxel edge, at its nearest in the shot, would still be under this many pixels (level L: an edge of 2^L h under `pixels`).", positive_up_to(1000.0))
    max_level: int = key(2, "", "Coarsest level: a voxel edge of 2^max_level h; trees outside the view in every frame take it. At most 2: the coarser levels' noise is not calibrated (docs/method.md).", at_least_up_to(0, 2))


SECTIONS: dict[str, type] = {
    "scene": SceneInfo,
    "time": TimeSpec,
    "trees": TreeSpec,
    "forest": ForestSpec,
    "lattice": LatticeSpec,
    "leaves": LeafSpec,
    "bones": BoneSpec,
    "contacts": ContactSpec,
    "noise": NoiseSpec,
    "wind": WindSpec,
    "render": RenderSpec,
    "camera": CameraSpec,
    "lod": LodSpec,
}
RENDER_SECTIONS = {"render", "camera"}  # not in the simulation's hash: re-rendering keeps the cache
LIST_SECTIONS = {"trees", "wind"}


@dataclass
class Scene:
    """A whole scene. Build it from a file with :func:`load_scene` or in code:
    ``Scene(trees=[TreeSpec(preset="conifer")], forest=ForestSpec(count=20, area=(60, 60)))``."""

    scene: SceneInfo = field(default_factory=SceneInfo)
    time: TimeSpec = field(default_factory=TimeSpec)
    trees: list[TreeSpec] = field(default_factory=lambda: [TreeSpec()])
    forest: ForestSpec = field(default_factory=ForestSpec)
    lattice: LatticeSpec = field(default_factory=LatticeSpec)
    leaves: LeafSpec = field(default_factory=LeafSpec)
    bones: BoneSpec = field(default_factory=BoneSpec)
    contacts: ContactSpec = field(default_factory=ContactSpec)
    noise: NoiseSpec = field(default_factory=NoiseSpec)
    wind: list[WindSpec] = field(default_factory=list)
    render: RenderSpec = field(default_factory=RenderSpec)
    camera: CameraSpec = field(default_factory=CameraSpec)
    lod: LodSpec = field(default_factory=LodSpec)
    source: Path | None = field(default=None, compare=False, repr=False)

    def validate(self) -> "Scene":
        origin = str(self.source) if self.source else "<python scene>"
        if not self.trees:
            raise SceneError.at(origin, ("trees",), "needs at least one species, got none")
        for name, cls in SECTIONS.items():
            value = getattr(self, name)
            items = value if name in LIST_SECTIONS else [value]
            for i, item in enumerate(items):
                path = (name, i) if name in LIST_SECTIONS and (len(items) > 1 or name == "wind") else (name,)
                if not isinstance(item, cls):
                    raise SceneError.at(origin, path, f"must be a {cls.__name__}, got {type(item).__name__}")
                _validate_section(item, origin, path)
        if self.noise.rate is not None:
            stride = (1.0 / self.dt) / self.noise.rate
            if stride < 1 - 1e-9 or abs(stride - round(stride)) > 1e-9:
                raise SceneError.at(origin, ("noise", "rate"), f"must divide the step rate {1.0 / self.dt:g} Hz (time.fps x "
                                    f"time.substeps), e.g. {1.0 / self.dt / 2:g} or {1.0 / self.dt:g}, got {self.noise.rate:g}")
        if self.noise_f_max <= self.noise.f_min:
            raise SceneError.at(origin, ("noise", "f_max"), f"must be > noise.f_min ({self.noise.f_min}), got {self.noise_f_max}")
        nyquist = 0.5 * self.noise_rate
        if self.noise_f_max > nyquist:
            raise SceneError.at(origin, ("noise", "f_max"), f"must be <= the noise's Nyquist frequency {nyquist:g} Hz "
                                f"(noise.rate / 2; noise.rate is {self.noise_rate:g} Hz), got {self.noise.f_max}")
        # Explicit integration: the lattice's fastest mode (checkerboard, ~17.3 k_link) must stay
        # within omega*dt <= 1.5 (stable up to 2).
        omega = math.sqrt(17.3 * self.lattice.k_link + self.lattice.k_tether)
        if omega * self.dt > 1.5:
            limit = (1.5 / self.dt) ** 2 / 17.3
            raise SceneError.at(origin, ("lattice", "k_link"), f"{self.lattice.k_link:g} is unstable at the time step {self.dt:.4g} s "
                                f"(needs <= {limit:.0f}); lower lattice.k_link or raise time.substeps")
        # Explicit damping: a step takes c dt of the velocity away; past 1 it reverses the motion,
        # past 2 the motion grows. Held to 1 (the start's wind-in raises it, capped at 1 too).
        for key, damping in ((("lattice", "damping"), self.lattice.damping), (("bones", "damping"), self.bones.damping)):
            if damping * self.dt > 1.0:
                raise SceneError.at(origin, key, f"{damping:g} 1/s takes more than the whole velocity away in one "
                                    f"step of {self.dt:.4g} s (time.fps x time.substeps; needs <= {1.0 / self.dt:.0f}): "
                                    f"lower {key_text(key)} or raise time.substeps")
        for i, wind in enumerate(self.wind):
            for k in range(1, len(wind.stages)):
                parent, stage = wind.stages[k - 1], wind.stages[k]
                if stage.split_age >= parent.lifetime:
                    raise SceneError.at(origin, ("wind", i, "stages", k, "split_age"), f"must be below the lifetime of stage {k} "
                                        f"({parent.lifetime:g} s), got {stage.split_age:g}: its parents would be dead")
            if wind.curve:
                self._import_curve(wind, origin, ("wind", i))
            elif wind.prim:
                raise SceneError.at(origin, ("wind", i, "prim"), "names a prim of a curve file, but wind.curve is not set")
            try:
                WindPath(wind.points, wind.kind)
            except ValueError as exc:
                raise SceneError.at(origin, ("wind", i, "points"), str(exc)) from None
        for i, tree in enumerate(self.trees):
            if tree.obj:
                path = self.resolve(tree.obj)
                if not path.is_file():
                    species = ("trees", i) if len(self.trees) > 1 else ("trees",)
                    raise SceneError.at(origin, (*species, "obj"), f"file not found: {path}")
        return self

    def _import_curve(self, wind, origin: str, key: tuple) -> None:
        """wind.points (and kind) from its curve file, once per file version (clsway.usd_curves)."""
        from .usd_curves import read_curve
        path = self.resolve(wind.curve)
        stamp = (str(path.resolve()), wind.prim, path.stat().st_mtime_ns if path.is_file() else None)
        imported = getattr(wind, "_imported", None)
        if imported is not None and imported[0] == stamp:
            return
        if wind.points:
            raise SceneError.at(origin, key, "points and curve: give one of them (points, or a curve file to read them from)")
        try:
            curve = read_curve(path, wind.prim, f"{origin}: {key_text((*key, 'curve'))}")
        except SceneError as exc:  # the curve file's own problems are the curve key's
            exc.key = exc.key or (*key, "curve")
            raise
        # millimetres, as the editor writes them when baked, so that a baked path hashes the same (+ 0.0: no -0.0)
        wind.points = tuple(tuple(round(float(x), 3) + 0.0 for x in p) for p in curve.points)
        wind.kind = curve.kind
        wind._imported = (stamp, curve)

    def curve_imports(self) -> dict[int, "object"]:
        """wind index -> the ImportedCurve its points came from (winds given by a curve file)."""
        return {i: w._imported[1] for i, w in enumerate(self.wind) if getattr(w, "_imported", None)}

    def resolve(self, relative: str) -> Path:
        p = Path(relative)
        if not p.is_absolute() and self.source is not None:
            p = self.source.parent / p
        return p

    def to_dict(self) -> dict:
        out = {}
        for name in SECTIONS:
            value = getattr(self, name)
            if name in LIST_SECTIONS:
                out[name] = [_section_dict(v) for v in value]
            else:
                out[name] = _section_dict(value)
        return out

    def hash(self, render: bool = False) -> str:
        """Content hash of the keys (not of the file's formatting). Caches are named by the
        simulation's keys only (``render=False``); EXRs also carry the hash of every key. With
        ``lod.enabled`` the camera and ``render.resolution`` choose the trees' levels, so they are
        simulation keys too; without, the ``lod`` section is left out."""
        data = {k: v for k, v in self.to_dict().items() if render or k not in RENDER_SECTIONS}
        for wind in data.get("wind", []):  # a curve file's points are what count, not its name
            wind.pop("curve", None)
            wind.pop("prim", None)
        if not self.lod.enabled:
            del data["lod"]  # off, the simulation is what it was before the section existed: caches stay valid
        elif not render:
            data["camera"], data["render.resolution"] = _section_dict(self.camera), list(self.render.resolution)
        text = json.dumps(data, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @property
    def frame_list(self) -> list[int]:
        return _frames.parse_frames(self.time.frames)

    @property
    def noise_rate(self) -> float:
        """How often the noise is sampled (Hz): the step rate in paper fidelity; else noise.rate,
        defaulting to 2 x fps where that divides the step rate (an even number of substeps), else fps."""
        if self.scene.fidelity == "paper":
            return 1.0 / self.dt
        if self.noise.rate is not None:
            return float(self.noise.rate)
        return (2 if self.time.substeps % 2 == 0 else 1) * self.time.fps

    @property
    def wind_in_steps(self) -> int:
        """Damped steps walking the trees into the wind before the settle's (improved fidelity, with a wind)."""
        return 0 if self.scene.fidelity == "paper" or not self.wind else round(self.time.wind_in / self.dt)

    @property
    def settle_steps(self) -> int:
        """Steps of the settle simulated before step 0, where the preroll is shorter (improved fidelity)."""
        return 0 if self.scene.fidelity == "paper" else max(0, round((self.time.settle - self.time.preroll) / self.dt))

    @property
    def startup_steps(self) -> int:
        """Steps before frame 0: the wind-in, the settle before step 0 and the preroll."""
        return self.wind_in_steps + self.settle_steps + round(self.time.preroll / self.dt)

    @property
    def noise_stride(self) -> int:
        """Simulation steps per noise sample."""
        return max(1, round(1.0 / (self.dt * self.noise_rate)))

    @property
    def noise_f_max(self) -> float:
        """The noise band's upper edge (Hz), defaulting to 0.2 x the noise's sample rate."""
        return self.noise.f_max if self.noise.f_max is not None else 0.2 * self.noise_rate

    @property
    def dt(self) -> float:
        """Simulation step (s)."""
        return 1.0 / (self.time.fps * self.time.substeps)


def _plain(v):
    if dataclasses.is_dataclass(v):
        return _section_dict(v)
    if isinstance(v, (tuple, list)):
        return [_plain(x) for x in v]
    return v


def _section_dict(obj) -> dict:
    return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj) if getattr(obj, f.name) is not None}


def _nested_section(hint):
    """The dataclass of a ``list[Section]`` key (an array of tables inside a section), else None."""
    if typing.get_origin(hint) is list:
        (arg,) = typing.get_args(hint)
        if dataclasses.is_dataclass(arg):
            return arg
    return None


def _hints(cls) -> dict:
    return typing.get_type_hints(cls)


def _coerce(value, hint, origin: str, key: tuple):
    """Check one TOML value against a field's type; return it normalised (tuples for arrays)."""
    kind = typing.get_origin(hint)
    if kind in (typing.Union, types.UnionType):
        inner = [a for a in typing.get_args(hint) if a is not type(None)]
        return _coerce(value, inner[0], origin, key)
    if kind is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, (list, tuple)):
            raise SceneError.at(origin, key, f"must be an array, got {_type_name(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], origin, (*key, i)) for i, v in enumerate(value))
        if len(value) != len(args):
            raise SceneError.at(origin, key, f"must be an array of {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, origin, (*key, i)) for i, (v, a) in enumerate(zip(value, args)))
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise SceneError.at(origin, key, f"must be true or false, got {_type_name(value)} {value!r}")
    if hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer() and math.isfinite(value):
            return int(value)
        raise SceneError.at(origin, key, f"must be an integer, got {_type_name(value)} {value!r}")
    if hint is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if not math.isfinite(value):
                raise SceneError.at(origin, key, f"must be a finite number, got {value!r}")
            return float(value)
        raise SceneError.at(origin, key, f"must be a number, got {_type_name(value)} {value!r}")
    if hint is str:
        if isinstance(value, str):
            return value
        raise SceneError.at(origin, key, f"must be a string, got {_type_name(value)} {value!r}")
    raise TypeError(f"unsupported scene type {hint!r} at {origin}: {key_text(key)}")


TYPE_NAMES = {bool: "boolean", int: "integer", float: "number", str: "string", list: "array", dict: "table"}


def _type_name(value) -> str:
    return TYPE_NAMES.get(type(value), type(value).__name__)


def _validate_section(obj, origin: str, path: tuple) -> None:
    hints = _hints(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        key = (*path, f.name)
        nested = _nested_section(hints[f.name])
        if nested is not None:
            if not isinstance(value, (list, tuple)):
                raise SceneError.at(origin, key, f"must be an array of tables, got {_type_name(value)}")
            items = []
            for i, item in enumerate(value):
                if isinstance(item, nested):
                    _validate_section(item, origin, (*key, i))
                    items.append(item)
                else:
                    items.append(_section_from_dict(nested, item, origin, (*key, i)))
            setattr(obj, f.name, items)
            check = f.metadata.get("check")
            if check and (problem := check(items)):
                raise SceneError.at(origin, key, problem)
            continue
        if value is None:
            if type(None) in typing.get_args(hints[f.name]):
                continue
            raise SceneError.at(origin, key, "must be set")
        value = _coerce(list(value) if isinstance(value, tuple) else value, hints[f.name], origin, key)
        setattr(obj, f.name, value)
        choices = f.metadata.get("choices")
        if choices and value not in choices:
            raise SceneError.at(origin, key, f"must be one of {', '.join(map(repr, choices))}, got {value!r}{_did_you_mean(value, choices)}")
        check = f.metadata.get("check")
        if check and (problem := check(value)):
            raise SceneError.at(origin, key, problem)


def _did_you_mean(word, options) -> str:
    close = difflib.get_close_matches(str(word), list(options), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


REPLACED_KEYS = {
    "render.sun_intensity": "replaced by render.sun_scale (a multiplier on the physical sun of Mitsuba's sunsky; the exposure is metered)",
    "render.sky_intensity": "replaced by render.sky_scale (a multiplier on the physical sky of Mitsuba's sunsky; the exposure is metered)",
}


def _section_from_dict(cls, data, origin: str, path: tuple):
    if not isinstance(data, dict):
        raise SceneError.at(origin, path, f"must be a table, got {_type_name(data)}")
    names = {f.name for f in dataclasses.fields(cls)}
    for k in data:
        key = (*path, str(k))
        if key_text(key) in REPLACED_KEYS:
            raise SceneError.at(origin, key, REPLACED_KEYS[key_text(key)])
        if k not in names:
            raise SceneError.at(origin, key, f"unknown key{_did_you_mean(k, names)}")
    obj = cls(**data)
    _validate_section(obj, origin, path)
    return obj


def scene_from_dict(data: dict, source: Path | None = None) -> Scene:
    origin = str(source) if source else "<python scene>"
    if not isinstance(data, dict):
        raise SceneError(f"{origin}: must be a table of sections")
    for k in data:
        if k not in SECTIONS:
            raise SceneError.at(origin, (str(k),), f"unknown section{_did_you_mean(k, SECTIONS)}")
    parts = {}
    for name, cls in SECTIONS.items():
        raw = data.get(name, [] if name == "wind" else [{}] if name in LIST_SECTIONS else {})
        if name in LIST_SECTIONS:
            if isinstance(raw, dict):
                parts[name] = [_section_from_dict(cls, raw, origin, (name,))]
            elif isinstance(raw, list):
                if not raw and name == "trees":
                    raise SceneError.at(origin, (name,), "needs at least one species, got none")
                parts[name] = [_section_from_dict(cls, item, origin, (name, i)) for i, item in enumerate(raw)]
            else:
                raise SceneError.at(origin, (name,), f"must be a table or an array of tables, got {_type_name(raw)}")
        else:
            parts[name] = _section_from_dict(cls, raw, origin, (name,))
    return Scene(**parts, source=source).validate()


def load_scene(path) -> Scene:
    """Read and validate a scene file; raises :class:`SceneError` naming file, key and problem."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise SceneError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError(f"{path}: cannot read: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{path}: invalid TOML: {exc}") from None
    return scene_from_dict(data, source=path)


def key_default(f: dataclasses.Field):
    """A declared key's default (a fresh copy where it is a list)."""
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()


def _key_type(hint) -> str:
    """A key's type in the words of the loader's messages; ``tables`` for an array of tables."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        hint = next(a for a in typing.get_args(hint) if a is not type(None))
    if _nested_section(hint) is not None:
        return "tables"
    return "array" if typing.get_origin(hint) is tuple else TYPE_NAMES[hint]


def section_reference(cls) -> dict:
    """Every key of a section, in the order declared, as a program builds a form from it: unit,
    meaning, choices, default (plain JSON; an array of tables as a list of tables), type, and
    whether it may be left unset (``optional``: its default is computed)."""
    hints = _hints(cls)
    return {f.name: {"unit": f.metadata["unit"], "doc": f.metadata["doc"], "choices": f.metadata.get("choices"),
                     "default": _plain(key_default(f)), "type": _key_type(hints[f.name]),
                     "optional": type(None) in typing.get_args(hints[f.name])}
            for f in dataclasses.fields(cls)}


def reference_markdown() -> str:
    """The README's table of every scene key (generated, so that it cannot drift)."""
    lines = ["| key | unit | default | meaning |", "| --- | --- | --- | --- |"]
    def rows(prefix, cls):
        hints = _hints(cls)
        for f in dataclasses.fields(cls):
            default = key_default(f)
            nested = _nested_section(hints[f.name])
            if nested is not None:
                shown = f"({len(default)} tables)"
            else:
                shown = "(see meaning)" if default is None else json.dumps(_plain(default))
            choices = f.metadata.get("choices")
            doc = f.metadata["doc"] + (f" One of: {', '.join(f'`{c}`' for c in choices)}." if choices else "")
            lines.append(f"| `{prefix}.{f.name}` | {f.metadata['unit']} | `{shown}` | {doc} |")
            if nested is not None:
                rows(f"{prefix}.{f.name}", nested)

    for name, cls in SECTIONS.items():
        rows(name, cls)
    return "\n".join(lines)
