"""Every default of scenemotion, in one place, as frozen dataclasses.

The CLI, tasks and flows pass these objects around rather than loose keyword arguments. Each has a
stable `digest()` that enters the cache key of the stage it configures: two configs with the same
field values have the same digest on every machine.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

from scenemotion.digest import sha256_json
from scenemotion.errors import ConfigError

UpAxis = Literal["z", "y"]


@dataclass(frozen=True)
class _Config:
    """Base: `digest()` over the class name, a schema version and every field."""

    #: bump when the meaning of a field or the output of the stage changes for the same values
    SCHEMA_VERSION = 1

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def digest(self) -> str:
        payload = {"config": type(self).__name__, "schema": self.SCHEMA_VERSION, **self.to_dict()}
        return sha256_json(payload)[:16]

    def replace(self, **changes: Any) -> "_Config":
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class PreprocessConfig(_Config):
    """Scene preprocessing: SDF grid, floor and walkability maps, BPS features.

    Distances in metres. The grid is axis-aligned in the z-up world frame.
    """

    up: UpAxis = "z"  #: up axis of the input file; y-up inputs are rotated to z-up on load
    voxel_m: float = 0.05  #: SDF voxel edge; also the cell size of every 2-D map
    pad_m: float = 0.25  #: grid padding past the scene's bounding box on every side
    body_radius_m: float = 0.2  #: radius of the vertical cylinder that stands for a body
    body_height_m: float = 1.7  #: height of that cylinder above the floor
    step_m: float = 0.1  #: the cylinder starts this far above the floor (thresholds, rugs)
    floor_tolerance_m: float = 0.05  #: ground within this of the floor level counts as floor
    #: openings up to this diameter in walls and floors (scan holes) do not join the room to what lies behind
    #: them; free space narrower than this is only kept where it opens onto the room (docs/design.md)
    seal_holes_m: float = 0.2
    surface_top_m: float = 1.6  #: the surface-height map looks down from this height above the floor
    bps_points: int = 1024  #: basis points per BPS feature (the paper uses 10^4; see docs/design.md, "Preprocessing")
    bps_stride_m: float = 0.2  #: BPS features at every cell of this stride that has ground below
    bps_radius_m: float = 1.0  #: half-edge of the 2 x 2 x 2 m crop, mapped onto the unit sphere
    bps_center_height_m: float = 1.0  #: crop centre above the floor
    bps_seed: int = 0  #: seed of the fixed basis point set

    def __post_init__(self) -> None:
        if self.up not in ("z", "y"):
            raise ConfigError(f"PreprocessConfig.up={self.up!r}: use 'z' or 'y'")
        positive = ("voxel_m", "body_radius_m", "body_height_m", "bps_stride_m", "bps_radius_m")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"PreprocessConfig.{name}={getattr(self, name)!r}: must be > 0")
        if not 0 < self.seal_holes_m <= 1.0:
            raise ConfigError(f"PreprocessConfig.seal_holes_m={self.seal_holes_m!r}: give a diameter in (0, 1] m")
        if self.pad_m < 0 or self.step_m < 0:
            raise ConfigError("PreprocessConfig.pad_m and step_m must be >= 0")
        if self.step_m >= self.body_height_m:
            raise ConfigError("PreprocessConfig.step_m must be below body_height_m")
        if self.bps_points < 1:
            raise ConfigError(f"PreprocessConfig.bps_points={self.bps_points}: must be >= 1")
        if self.voxel_m > 0.5:
            raise ConfigError(f"PreprocessConfig.voxel_m={self.voxel_m}: at most 0.5 m, or walls vanish")


@dataclass(frozen=True)
class RoomConfig(_Config):
    """Procedural furnished rooms (`scenemotion make-room`)."""

    wall_height_m: float = 2.6
    wall_thickness_m: float = 0.1
    floor_thickness_m: float = 0.1
    door_width_m: float = 0.9  #: apartments: the door between the two rooms
    door_height_m: float = 2.05
    clearance_m: float = 0.6  #: free floor kept in front of seats, beds and around tables
    max_faces_per_item: int = 2500  #: furniture meshes are decimated to this many faces
    library: str = "BlendSwap-CC-0"  #: which Sweet Home 3D library to draw furniture from


@dataclass(frozen=True)
class ScanConfig(_Config):
    """A furnished room turned into a scan-like shell (`scenemotion make-room --scan`): what a depth scanner
    standing in the room would capture, with the flaws of real scans (Matterport, ScanNet, PROX)."""

    viewpoints: int = 48  #: scanner positions on the free floor of the room(s)
    rays_per_viewpoint: int = 60_000  #: a face is kept when a ray from some viewpoint hits it first
    viewpoint_heights_m: tuple[float, ...] = (0.6, 1.2, 1.7)  #: heights above the floor the scanner stands at
    max_edge_m: float = 0.05  #: faces are subdivided to this edge length first (holes, noise and visibility per patch)
    holes_per_m2: float = 0.25  #: holes punched per m² of wall and floor surface
    max_hole_diameter_m: float = 0.2  #: hole diameters are drawn uniformly in [0, this]
    noise_m: float = 0.005  #: standard deviation of the Gaussian vertex noise
    ceiling: bool = True  #: add the ceiling a scanner sees (False: an open top, as many scans have)


DEFAULT_PREPROCESS = PreprocessConfig()
DEFAULT_ROOM = RoomConfig()
DEFAULT_SCAN = ScanConfig()


@dataclass(frozen=True)
class BodyConfig(_Config):
    """The body model every stage uses: Anny by default, SMPL-X from the user's own licensed files.

    `topology` is the mesh for scoring, training and optimisation, `export_topology` the one written
    with `--export-vertices`. The phenotype fields are Anny's shape parameters in [0, 1]: Anny's own
    defaults (0.5) except `age`, which Anny's 0.5 puts at a 13-year-old. data/body/ ships this shape.
    """

    name: str = "anny"  #: "anny" or "smplx"
    topology: str = "lowres"  #: "lowres" (Anny notoes_collapse10pc, 1229 vertices) or "full" (13718)
    export_topology: str = "full"
    gender: float = 0.5  #: 0 male, 1 female
    age: float = 0.7857  #: ≈ 30 years by Anny's calibration (0.77 ↔ 18 y, 0.83 ↔ 64 y)
    muscle: float = 0.5
    weight: float = 0.5
    height: float = 0.5
    proportions: float = 0.5
    smplx_model_path: str = ""  #: SMPL-X only: SMPLX_<GENDER>.npz or the folder holding it
    smplx_gender: str = "neutral"

    def __post_init__(self) -> None:
        for name in ("topology", "export_topology"):
            if getattr(self, name) not in ("lowres", "full"):
                raise ConfigError(f"BodyConfig.{name}={getattr(self, name)!r}: use 'lowres' or 'full'")
        for name, value in self.phenotype().items():
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"BodyConfig.{name}={value!r}: Anny phenotype values lie in [0, 1]")
        if self.name == "smplx" and not self.smplx_model_path:
            raise ConfigError("BodyConfig.name='smplx' needs smplx_model_path (your SMPL-X .npz or its folder)")

    def phenotype(self) -> dict[str, float]:
        """Anny phenotype parameters by name."""
        return {k: float(getattr(self, k)) for k in ("gender", "age", "muscle", "weight", "height", "proportions")}


DEFAULT_BODY = BodyConfig()


@dataclass(frozen=True)
class CorpusConfig(_Config):
    """The procedural training corpus (`scenemotion corpus build`)."""

    rooms: int = 6  #: procedural rooms, kinds cycling through `kinds`
    minutes_per_room: float = 3.0
    episode_s: float = 60.0  #: one continuous sequence lasts about this long
    test_fraction: float = 0.25  #: share of rooms held out (always rooms with a bed or sofa)
    seed: int = 0
    fps: float = 30.0
    kinds: tuple[str, ...] = ("living", "bedroom", "apartment", "dining", "office")
    mocap: bool = True  #: add the CMU clips (train split) when their folder exists
    mocap_folder: str = "/usr/share/assimp/models/BVH"  #: Debian package assimp-testmodels
    max_joint_speed_mps: float = 5.0  #: mocap frames faster than this are cut out
    #: squatting down, sitting down on a chair and getting up from either settled onto the support under them
    #: (the blend sinks the feet up to 11 cm into the floor half way down: docs/design.md, "Body and corpus");
    #: off by default, as the shipped checkpoints were trained without it and retraining on it measured worse
    settle_transitions: bool = False

    def __post_init__(self) -> None:
        if self.rooms < 1 or self.minutes_per_room <= 0 or self.episode_s <= 0:
            raise ConfigError("CorpusConfig: rooms >= 1, minutes_per_room > 0 and episode_s > 0")
        if not 0 < self.test_fraction < 1:
            raise ConfigError(f"CorpusConfig.test_fraction={self.test_fraction}: must lie in (0, 1)")


DEFAULT_CORPUS = CorpusConfig()


@dataclass(frozen=True)
class AnchorConfig(_Config):
    """Stage 1, human-scene interaction anchors (`scenemotion anchors`, paper §3.2 and supplement).

    Candidates: the contact point of the pose on a grid of `candidate_stride_m` × `yaws` headings.
    Heights: the floor for standing actions, seat / bed tops from the surface-height map for sit / lie
    (within the `*_band_m` heights above the floor). Score (lower is better, POSA-like): contact
    distance of the action's contact part + penetration of the body + semantic mismatch of the contact
    part + the same-action penalty S; the anchor is drawn among the `top_k` best with the seed.
    """

    candidate_stride_m: float = 0.1  #: translation candidates: grid step of the contact point
    yaws: int = 8  #: orientation candidates per translation, uniform about +z
    score_vertex_stride: int = 6  #: every n-th body vertex (plus all contact vertices) enters the score
    seat_band_m: tuple[float, float] = (0.3, 0.65)  #: "sit": surface heights above the floor that are seats
    lie_band_m: tuple[float, float] = (0.25, 0.7)  #: "lie": surface heights that are beds / sofa seats
    seat_min_area_m2: float = 0.08  #: a seat is a connected patch of the seat band at least this large
    lie_min_area_m2: float = 0.6  #: a bed / sofa is a connected patch of the lie band at least this large
    lie_min_length_m: float = 1.5  #: ... that is about a body long (its principal extent; a coffee table is not)
    lie_min_width_m: float = 0.45  #: ... and wide enough for a torso
    lie_min_on_support: float = 0.8  #: a lie anchor puts at least this share of its vertices over its bed / sofa
    lie_float_m: float = 0.1  #: "lie": vertices farther than this from every surface float (a raised leg) ...
    w_floating: float = 10.0  #: ... and cost this much per metre of mean excess over the body
    contact_gap_m: float = 0.005  #: the contact part's lowest vertex is put this far above the surface
    w_contact: float = 1.0  #: weight of the mean |SDF| of the contact vertices (metres)
    w_penetration: float = 10.0  #: weight of the mean penetration depth over scored vertices (metres)
    w_semantic: float = 0.5  #: weight of the share of contact vertices touching a wrong label
    w_support: float = 0.5  #: "lie": weight of the share of body vertices not over the bed / sofa
    max_penetration_m: float = 0.01  #: candidates whose mean penetration exceeds this are invalid
    max_depth_m: float = 0.03  #: shortlisted candidates with a vertex deeper than this are kept only if none is not
    same_action_penalty: bool = True  #: the paper's S
    w_same_action: float = 0.05  #: height of S: a Gaussian bump, the max over same-action anchors
    same_action_radius_m: float = 0.5  #: its standard deviation
    top_k: int = 10  #: sample among this many best candidates ...
    temperature: float = 0.01  #: ... with probabilities softmax(-score / temperature)
    refiner: bool = True  #: the paper's R (Place Refiner offsets)
    optimize: bool = True  #: L-BFGS anchor optimisation
    opt_iterations: int = 30  #: L-BFGS iterations (paper: 10; 30 with the stronger penetration weight takes a
    #: lying body's deepest vertex from 5-10 cm to 1-5 cm inside the bed, docs/design.md "Stage 1")
    opt_lr: float = 1.0  #: L-BFGS initial step (strong-Wolfe line search; paper: 1e-3, see docs/design.md)
    w_opt_contact: float = 1.0
    w_opt_penetration: float = 200.0
    w_opt_pose_reg: float = 0.05
    w_opt_orient_reg: float = 0.05
    w_opt_transl_reg: float = 1.0
    w_opt_support: float = 50.0  #: the resting parts (lie: all but the arms; sit, stand: the soles) on a surface ...
    opt_support_m: float = 0.02  #: ... from this far above it on
    checkpoint_dir: str = "data/checkpoints"  #: where `anchor_pose_cvae.pt` and `anchor_place_refiner.pt` live

    def __post_init__(self) -> None:
        if not self.candidate_stride_m > 0 or self.yaws < 1 or self.score_vertex_stride < 1:
            raise ConfigError("AnchorConfig: candidate_stride_m > 0, yaws >= 1, score_vertex_stride >= 1")
        if self.top_k < 1 or not self.temperature > 0:
            raise ConfigError("AnchorConfig: top_k >= 1 and temperature > 0")
        for name in ("seat_band_m", "lie_band_m"):
            lo, hi = getattr(self, name)
            if not 0 <= lo < hi:
                raise ConfigError(f"AnchorConfig.{name}={getattr(self, name)!r}: need 0 <= low < high")
        if self.opt_iterations < 0:
            raise ConfigError("AnchorConfig.opt_iterations must be >= 0")


DEFAULT_ANCHORS = AnchorConfig()


@dataclass(frozen=True)
class AnchorTrainConfig(_Config):
    """Training of the anchor models (pose CVAE and Place Refiner) on the corpus's train split."""

    steps: int = 2000  #: Adam steps per model
    batch: int = 256
    lr: float = 1e-3
    kl_weight: float = 1e-2  #: weight of the KL term against the (normalised) reconstruction
    refiner_frames_per_action: int = 1500  #: corpus frames per action drawn for the Place Refiner
    seed: int = 0


@dataclass(frozen=True)
class PlanConfig(_Config):
    """Stage 2 path planning (paper §3.3): A* on the walkability grid with cost g + h + λ(1 − m).

    Costs are in grid cells (an axis step costs 1, a diagonal √2); λ·(1 − m) is added per edge, with m
    from the Neural Mapper ("neural"), an independent random vector per cell ("random"), one random
    vector shared by all cells ("shared"), or absent ("standard").
    """

    #: λ, weight of the feasibility term per edge, in cell lengths (chosen on Table 2, docs/results.md)
    lam: float = 3.0
    corner_cutting: bool = False  #: allow a diagonal step past a blocked orthogonal neighbour
    snap_max_m: float = 1.3  #: an anchor off the walkable grid connects to a walkable cell at most this far (the
    #: middle of a double bed, 0.8 m in, is 1.0 m from the nearest cell a body stands on)
    avoid_margin_m: float = 0.2  #: avoid-regions grow by this (the body radius) before masking cells
    smooth_m: float = 0.25  #: Gaussian smoothing of the polyline, halved until it stays on walkable cells
    step_m: float = 0.05  #: spacing of the output polyline
    checkpoint_dir: str = "data/checkpoints"  #: where `neural_mapper.pt` lives

    def __post_init__(self) -> None:
        if self.lam < 0:
            raise ConfigError(f"PlanConfig.lam={self.lam!r}: must be >= 0")
        for name in ("snap_max_m", "step_m"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"PlanConfig.{name}={getattr(self, name)!r}: must be > 0")
        if self.avoid_margin_m < 0 or self.smooth_m < 0:
            raise ConfigError("PlanConfig.avoid_margin_m and smooth_m must be >= 0")


DEFAULT_PLAN = PlanConfig()



@dataclass(frozen=True)
class CompletionConfig(_Config):
    """Stage 3 motion completion (paper §3.4 and supplement): Path Refiner + Motion Synthesizer.

    Each planned path is split into equal pieces of at most `piece_length_m` (the piece next to a sit / lie /
    squat anchor covers its connector, at least `transition_piece_m`); every split point gets an
    intermediate "walk" anchor; each piece is completed in `frames` (M) frames by the networks.
    """

    frames: int = 60  #: M, frames per piece (paper: 60)
    fps: float = 30.0
    piece_length_m: float = 1.6  #: longest path length of one piece (M frames: at most 0.8 m/s); paths split into equal pieces
    transition_piece_m: float = 0.5  #: least path length of the piece next to a sit / lie / squat anchor (else its connector)
    intermediate_action: str = "walk"  #: action label of the intermediate anchors at split points
    scene_points: int = 256  #: points of the local scene context (PointNet input)
    context_half_m: float = 1.5  #: scene points come from a box of ±this around the piece centre (x, y)
    hold_frames: int = 15  #: frames the body rests at each interaction anchor before and after moving
    path_refiner: bool = True  #: False gives the paper's "Ours*" (the planned path is used as is)
    seam_blend_frames: int = 8  #: frames on each side of a join that are blended for continuity
    checkpoint_dir: str = "data/checkpoints"  #: where `completion.pt` lives

    def __post_init__(self) -> None:
        if self.frames < 4 or not self.fps > 0 or not self.piece_length_m > 0:
            raise ConfigError("CompletionConfig: frames >= 4, fps > 0 and piece_length_m > 0")
        if self.scene_points < 1 or self.hold_frames < 0 or self.seam_blend_frames < 0:
            raise ConfigError("CompletionConfig: scene_points >= 1, hold_frames >= 0, seam_blend_frames >= 0")


DEFAULT_COMPLETION = CompletionConfig()


@dataclass(frozen=True)
class FootPlantConfig(_Config):
    """Planted feet (`scenemotion.optimize.footplant`): on every stretch where the body is on its feet, a
    footstep schedule along the pelvis's travel and a leg IK that holds each stance foot still on the floor.

    Shares are of one gait cycle (two steps) per foot: flat (ankle still) + roll (heel up about the toes) +
    swing = 1. Step length per leg length follows the form of Alexander's dimensionless walking relation,
    stride / leg = `stride_coefficient` · (v² / g leg)^`stride_exponent` (Alexander 1984: 2.3 and 0.3 across
    species), its coefficient fitted to the CMU walking clips the corpus uses (0.67 leg lengths a step at
    0.72 m/s, `benchmarks/gait.py`), clamped to [`min_step_legs`, `max_step_legs`].
    """

    enabled: bool = True
    on_feet_ratio: float = 0.45  #: pelvis at least this share of its standing height above the floor ...
    max_tilt_deg: float = 60.0  #: ... and the trunk tilted less than this ...
    max_thigh_deg: float = 60.0  #: ... and the thighs (mean of both) less than this from straight down: the feet belong on the floor
    upright_ratio: float = 0.65  #: only above this share of the standing pelvis height does the body step ...
    step_max_stretch_mps: float = 0.2  #: ... and only while its legs (pelvis over the lower ankle) stretch or bend slower
    min_frames: int = 8  #: shorter on-feet stretches are left as they are
    flat_share: float = 0.45
    roll_share: float = 0.15
    swing_share: float = 0.40
    toe_off_deg: float = 30.0  #: foot pitch at toe-off
    swing_height_m: float = 0.10  #: ankle lift at mid-swing above the straight line from toe-off to landing
    step_width_m: float = 0.11  #: ankle to ankle across the walking direction
    turn_radius_m: float = 0.15  #: turning on the spot counts as this radius times the angle of travel
    stride_coefficient: float = 3.1
    stride_exponent: float = 0.3
    pelvis_bob_m: float = 0.015  #: pelvis rise and fall (peak to peak) added over a step, at 0.64 leg lengths a step
    min_step_legs: float = 0.3
    max_step_legs: float = 0.85
    move_m: float = 0.05  #: a foot whose position at the stretch's end is this far from its start steps
    blend_frames: int = 6  #: the correction fades in and out over this many frames where a stretch starts or ends mid-motion
    lift_sunk_body: bool = True  #: a body whose flat foot is below the floor comes up (`footplant.pelvis_lift`), not its knees bent

    def __post_init__(self) -> None:
        shares = (self.flat_share, self.roll_share, self.swing_share)
        if min(shares) < 0 or abs(sum(shares) - 1.0) > 1e-6 or self.swing_share <= 0:
            raise ConfigError(f"FootPlantConfig: flat_share + roll_share + swing_share must be 1 (swing > 0), "
                              f"got {shares}")
        if not 0 < self.on_feet_ratio <= self.upright_ratio or self.min_frames < 2 or self.blend_frames < 0:
            raise ConfigError("FootPlantConfig: 0 < on_feet_ratio <= upright_ratio, min_frames >= 2, blend_frames >= 0")
        if not 0 < self.min_step_legs <= self.max_step_legs:
            raise ConfigError("FootPlantConfig: 0 < min_step_legs <= max_step_legs")
        if not self.step_max_stretch_mps > 0:
            raise ConfigError(f"FootPlantConfig: step_max_stretch_mps must be > 0, got {self.step_max_stretch_mps}")


DEFAULT_FOOT_PLANT = FootPlantConfig()


@dataclass(frozen=True)
class MotionOptimConfig(_Config):
    """Motion optimisation after completion (supplement; Wang et al. 2021): Adam on the whole sequence.

    Terms (`scenemotion.optimize.losses`): stance feet on the ground and not sliding, scene penetration
    (SDF; the floor as a half-space), support (some vertex near a surface in every frame), smoothness (second
    differences), jump (no vertex faster than the input or `max_vertex_move_m` per frame), fidelity to the
    synthesized trajectory and pose, and the anchors (pinned by default, else the w_anchor term).
    """

    iterations: int = 100  #: paper: 100 (80 was faster but moved one sequence's worst frame more: docs/performance.md, "Throughput")
    lr: float = 1e-2  #: paper: 1e-2
    w_foot_contact: float = 100.0  #: m² gap of stance soles; 1 left stance feet up to 6 cm off the floor
    w_foot_skate: float = 1.0
    w_penetration: float = 10.0
    w_support: float = 100.0  #: m² gap beyond `support_margin_m` between the body and its nearest surface, per frame
    support_margin_m: float = 0.02  #: a frame whose nearest vertex is this close to a surface is supported
    w_smooth: float = 1.0
    w_jump: float = 100.0  #: m² per frame, summed over vertices: a vertex moving more than `max_vertex_move_m` per frame
    max_vertex_move_m: float = 0.08  #: ... allowed: the larger of this and the vertex's move in the input (margin under 0.1 m)
    w_fidelity: float = 1.0
    w_anchor: float = 1000.0  #: with pin_anchors=False: a mean over the few anchor frames, holds them to ~1 mm
    w_pose_fidelity: float = 10.0  #: keeps the pose code near the synthesized one (0.1 let bones no term reads drift: FD 1.05 vs 0.99)
    stance_speed_mps: float = 0.25  #: a foot slower than this (before optimisation) is in stance
    stance_height_m: float = 0.05  #: ... and at most this far above the floor
    penetration_vertex_stride: int = 4  #: every n-th body vertex (plus the soles) enters the penetration term
    penetration_contact_tolerance_m: float = 0.02  #: buttocks and back may sink this far into seats and beds
    scene_vertices_per_frame: int = 96  #: the scene terms read this many vertices per frame, those nearest a surface (0: all)
    active_refresh_steps: int = 10  #: ... chosen anew every this many Adam steps
    window_margin_frames: int = 12  #: the steps pose only the frames within this many of one that needs work (0: all frames; `optimize.windows`)
    window_depth_m: float = 0.001  #: ... a frame with a vertex deeper than this past its tolerance needs work
    settle_margin_m: float = 0.01  #: after optimising, a floating body comes down to this gap (`settle_onto_support`; 0: off)
    residual_sigma_frames: float = 2.0  #: residuals are smoothed in time by a Gaussian of this sigma (0: per frame)
    pin_anchors: bool = True  #: anchor frames keep their input exactly (else only the w_anchor term holds them)
    anchor_taper_frames: int = 6  #: ... and the residual rises from 0 to full over this many frames either side
    plant: FootPlantConfig = FootPlantConfig()  #: planted feet before and after the Adam steps
    replant_max_m: float = 0.02  #: the planting after the Adam steps fades out where it would move a vertex further (0: no cap)
    retime_max_move_m: float = 0.1  #: last, stretches where a vertex moves further in a frame get more frames (`optimize.retime`; 0: off)

    def __post_init__(self) -> None:
        if (self.iterations < 0 or not self.lr > 0 or self.penetration_vertex_stride < 1
                or self.penetration_contact_tolerance_m < 0 or self.stance_speed_mps < 0
                or self.residual_sigma_frames < 0 or self.scene_vertices_per_frame < 0 or self.active_refresh_steps < 1
                or self.settle_margin_m < 0 or self.anchor_taper_frames < 0 or self.retime_max_move_m < 0
                or self.window_margin_frames < 0 or self.window_depth_m < 0):
            raise ConfigError("MotionOptimConfig: iterations >= 0, lr > 0, penetration_vertex_stride >= 1, "
                              "penetration_contact_tolerance_m, stance_speed_mps, residual_sigma_frames, "
                              "scene_vertices_per_frame, settle_margin_m, anchor_taper_frames, retime_max_move_m, "
                              "window_margin_frames, window_depth_m >= 0, "
                              "active_refresh_steps >= 1")


DEFAULT_MOTION_OPTIM = MotionOptimConfig()


@dataclass(frozen=True)
class PopulateConfig(_Config):
    """The main job (`scenemotion populate`): every stage's config plus which variant of each stage runs.

    Its digest covers every nested config, so any change of a default reaches the cache keys.
    """

    preprocess: PreprocessConfig = PreprocessConfig()
    body: BodyConfig = BodyConfig()
    anchors: AnchorConfig = AnchorConfig()
    plan: PlanConfig = PlanConfig()
    completion: CompletionConfig = CompletionConfig()
    optim: MotionOptimConfig = MotionOptimConfig()
    plan_method: str = "neural"  #: neural | standard | random | shared (Table 2)
    completion_method: str = "ours"  #: ours | ours_star (no Path Refiner) | linear (Table 3 baseline)
    optimize: bool = True  #: run the motion optimisation
    export_vertices: bool = False  #: also store body vertices (T, V, 3) and faces in motion.npz
    preview: bool = True  #: write preview.png per sample
    glb: bool = True  #: write motion.glb (the animated body) per sample
    glb_format: str = "skinned"  #: "skinned" (an armature and its animation) or "morph" (one morph target per frame)
    glb_room: str = "separate"  #: "separate": <out>/<scene_id>/room.glb once per scene; "embed": in each motion.glb
    glb_full_body: bool = False  #: skin `body.export_topology` (Anny full, 13718 vertices) in motion.glb
    bvh: bool = True  #: write motion.bvh (the skeleton's motion, y-up) per sample

    def __post_init__(self) -> None:
        if self.glb_format not in ("skinned", "morph"):
            raise ConfigError(f"PopulateConfig.glb_format={self.glb_format!r}: use skinned or morph")
        if self.glb_room not in ("separate", "embed"):
            raise ConfigError(f"PopulateConfig.glb_room={self.glb_room!r}: use separate or embed")
        if self.plan_method not in ("neural", "standard", "random", "shared"):
            raise ConfigError(f"PopulateConfig.plan_method={self.plan_method!r}: use neural, standard, random or shared")
        if self.completion_method not in ("ours", "ours_star", "linear"):
            raise ConfigError(f"PopulateConfig.completion_method={self.completion_method!r}: use ours, ours_star or linear")

    def with_checkpoints(self, checkpoint_dir: str) -> "PopulateConfig":
        """The same config with every stage reading its checkpoints from `checkpoint_dir`."""
        return dataclasses.replace(self, anchors=self.anchors.replace(checkpoint_dir=checkpoint_dir),
                                   plan=self.plan.replace(checkpoint_dir=checkpoint_dir),
                                   completion=self.completion.replace(checkpoint_dir=checkpoint_dir))


DEFAULT_POPULATE = PopulateConfig()


def with_overrides(config: _Config, overrides: dict[str, Any] | None, where: str = "config") -> Any:
    """`config` with fields replaced from a JSON-like dict; nested configs take nested dicts,
    e.g. `{"optim": {"iterations": 10}, "glb": False}`. An unknown field raises ConfigError naming it."""
    if not overrides:
        return config
    known = {f.name: f for f in dataclasses.fields(config)}
    changes: dict[str, Any] = {}
    for name, value in overrides.items():
        if name not in known:
            raise ConfigError(f"{where}.{name}: no such setting of {type(config).__name__}; "
                              f"known: {', '.join(sorted(known))}")
        current = getattr(config, name)
        if isinstance(current, _Config):
            if not isinstance(value, dict):
                raise ConfigError(f"{where}.{name}: give a mapping of {type(current).__name__} settings")
            value = with_overrides(current, value, f"{where}.{name}")
        elif isinstance(current, tuple) and isinstance(value, list):
            value = tuple(value)
        changes[name] = value
    return dataclasses.replace(config, **changes)


@dataclass(frozen=True)
class CompletionTrainConfig(_Config):
    """Training of the stage-3 networks (Path Refiner + Motion Synthesizer) end to end on corpus clips.

    Clip length, scene points and context box come from `CompletionConfig` (frames, scene_points,
    context_half_m). Architecture: width 256 and a 32-d latent as in the paper, `layers` Transformer
    layers per encoder / decoder (paper: 8) over tokens of `patch` frames each
    (see docs/design.md, "Stage 3: completion").
    """

    clip_stride: int = 10  #: frames from one clip's start to the next within a sequence
    steps: int = 1250  #: Adam steps (the shipped checkpoint: about 22 min on one busy CPU thread)
    batch: int = 32
    lr: float = 3e-4  #: peak learning rate (linear warm-up, then cosine decay to 10 %)
    warmup_steps: int = 100
    grad_clip: float = 1.0  #: max global gradient norm
    kl_weight: float = 1e-3  #: weight of each CVAE's KL (nats, summed over the latent) against the normalised MSE
    vel_weight: float = 1.0  #: weight of the frame-difference (velocity) reconstruction term
    width: int = 256  #: model width (paper)
    latent: int = 32  #: latent size (paper)
    layers: int = 2  #: Transformer layers per encoder and per decoder (paper: 8)
    heads: int = 4
    ff: int = 512  #: feed-forward width of each Transformer layer
    patch: int = 3  #: frames per Transformer token (1 = one token per frame, as ACTOR)
    dropout: float = 0.1
    eval_clips: int = 256  #: test clips for the sampled-motion and per-joint metrics (all test clips for the rest)
    threads: int = 1  #: torch threads (one is faster than two on the shared, busy cores)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.steps < 0 or self.batch < 1 or not self.lr > 0 or self.clip_stride < 1:
            raise ConfigError("CompletionTrainConfig: steps >= 0, batch >= 1, lr > 0 and clip_stride >= 1")
        if self.kl_weight < 0 or self.vel_weight < 0 or self.layers < 1 or self.patch < 1 or self.threads < 1:
            raise ConfigError("CompletionTrainConfig: kl_weight, vel_weight >= 0; layers, patch, threads >= 1")
