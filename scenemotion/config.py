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
    surface_top_m: float = 1.6  #: the surface-height map looks down from this height above the floor
    bps_points: int = 1024  #: basis points per BPS feature (the paper uses 10^4; see README)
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


DEFAULT_PREPROCESS = PreprocessConfig()
DEFAULT_ROOM = RoomConfig()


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
    contact_gap_m: float = 0.005  #: the contact part's lowest vertex is put this far above the surface
    w_contact: float = 1.0  #: weight of the mean |SDF| of the contact vertices (metres)
    w_penetration: float = 10.0  #: weight of the mean penetration depth over scored vertices (metres)
    w_semantic: float = 0.5  #: weight of the share of contact vertices touching a wrong label
    w_support: float = 0.5  #: "lie": weight of the share of body vertices not over the bed / sofa
    max_penetration_m: float = 0.01  #: candidates whose mean penetration exceeds this are invalid
    same_action_penalty: bool = True  #: the paper's S
    w_same_action: float = 0.05  #: height of S: a Gaussian bump, the max over same-action anchors
    same_action_radius_m: float = 0.5  #: its standard deviation
    top_k: int = 10  #: sample among this many best candidates ...
    temperature: float = 0.01  #: ... with probabilities softmax(-score / temperature)
    refiner: bool = True  #: the paper's R (Place Refiner offsets)
    optimize: bool = True  #: L-BFGS anchor optimisation
    opt_iterations: int = 10  #: L-BFGS iterations (paper: 10)
    opt_lr: float = 1.0  #: L-BFGS initial step (strong-Wolfe line search; paper: 1e-3, see README)
    w_opt_contact: float = 1.0
    w_opt_penetration: float = 40.0
    w_opt_pose_reg: float = 0.05
    w_opt_orient_reg: float = 0.05
    w_opt_transl_reg: float = 1.0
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

    lam: float = 3.0  #: λ, weight of the feasibility term per edge, in cell lengths (chosen on Table 2, README)
    corner_cutting: bool = False  #: allow a diagonal step past a blocked orthogonal neighbour
    snap_max_m: float = 1.0  #: an anchor off the walkable grid connects to a walkable cell at most this far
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

