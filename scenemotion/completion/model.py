"""Stage 3 networks (paper §3.4 and supplement): the Path Refiner and the Motion Synthesizer, two
Transformer CVAEs in the style of ACTOR (Petrovich et al. 2021), trained end to end together.

Everything is in the piece's local frame (`scenemotion.completion.frames`), M frames per piece.

- Encoder (both nets): the M frames of the target, embedded and added to the sinusoidal positional
  encoding (plus the path encoding), after learnable μ and Σ tokens and the condition tokens (scene,
  start anchor, end anchor); a Transformer encoder; μ, log σ² (32-d) read from the first two outputs.
- Decoder (both nets): M time queries = sinusoidal positional encoding + a linear encoding of a
  path per frame, with the start and end anchor tokens before and after them; a Transformer decoder
  whose memory is the latent (one token) and the scene token (a PointNet over local scene points).
- Path Refiner: path encoding = the planned path (x, y, cos φ, sin φ); outputs pelvis (x, y, z) and
  (cos φ, sin φ) per frame. Motion Synthesizer: path encoding = the refined path (x, y, z, cos φ,
  sin φ); outputs the pose code (D) and the heading-free root orientation (6D) per frame; the global
  orientation is Rz(φ) · canonical (`scenemotion.anchors.sample.with_heading`).

The Path Refiner also gets the anchor tokens (the paper gives them to the Motion Synthesizer only):
without them it cannot know the pelvis height at the ends (a seated start is 0.5 m lower) nor the
anchors' headings. Both decoders predict a residual to a baseline built from the conditions
(`path_baseline`: the planned x, y, the pelvis height and the yaw blended linearly between the
anchors; `_motion_base_features`: the anchors' poses blended linearly), with zero-initialised output
layers, so a prior sample starts and ends at its anchors. Inputs and outputs are normalised inside
the model by buffers set from the training clips (`set_normalisation`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Sequence

import torch
from torch import Tensor, nn

from scenemotion.anchors.actions import ANCHOR_ACTIONS
from scenemotion.body.pose_code import rotmat_to_6d, sixd_to_rotmat, with_heading
from scenemotion.completion.context import EMPTY_POINT
from scenemotion.errors import ConfigError
from scenemotion.nn.cvae import kl_to_standard_normal, prior_latents, reparameterise

LATENT = 32  #: latent size of both CVAEs (supplement)
WIDTH = 256  #: model width (supplement)
#: floors of the normalisation standard deviations (metres for positions, 6D units for rotations)
TRANSL_STD_MIN = 0.05
MOTION_STD_MIN = 0.01
SCENE_STD_MIN = 0.05


# ---- typed inputs and outputs ------------------------------------------------------------------------------


@dataclass
class CompletionCondition:
    """Inputs of one batch of B pieces, all in each piece's local frame (metres, radians).

    Anchors: `*_pose` (B, D) pose code, `*_orient` (B, 6) root orientation with the heading removed,
    `*_transl` (B, 3) pelvis position, `*_action` (B, A) one-hot over the model's actions, `*_yaw` (B,)
    the anchor's local heading (optional: None takes the planned path's φ at that end).
    `planned` (B, M, 4) planned path x, y, cos φ, sin φ; `scene` (B, N, 3) local scene points.
    """

    start_pose: Tensor
    start_orient: Tensor
    start_transl: Tensor
    start_action: Tensor
    end_pose: Tensor
    end_orient: Tensor
    end_transl: Tensor
    end_action: Tensor
    planned: Tensor
    scene: Tensor
    start_yaw: Tensor | None = None
    end_yaw: Tensor | None = None

    @property
    def batch(self) -> int:
        return int(self.start_pose.shape[0])

    def select(self, idx: Tensor | Sequence[int] | slice) -> "CompletionCondition":
        """The pieces at `idx` (same fields)."""
        return CompletionCondition(**{f.name: None if getattr(self, f.name) is None else getattr(self, f.name)[idx]
                                      for f in fields(self)})

    def yaws(self) -> tuple[Tensor, Tensor]:
        """(start yaw (B,), end yaw (B,)): the given ones, else the planned path's φ at its ends."""
        phi = torch.atan2(self.planned[..., 3], self.planned[..., 2])
        start = self.start_yaw if self.start_yaw is not None else phi[:, 0]
        end = self.end_yaw if self.end_yaw is not None else phi[:, -1]
        return start, end


@dataclass
class CompletionTarget:
    """A ground-truth clip in its local frame: transl (B, M, 3), yaw (B, M), canonical_orient (B, M, 6)
    (heading-free root orientation), pose (B, M, D)."""

    transl: Tensor
    yaw: Tensor
    canonical_orient: Tensor
    pose: Tensor

    def select(self, idx: Tensor | Sequence[int] | slice) -> "CompletionTarget":
        return CompletionTarget(self.transl[idx], self.yaw[idx], self.canonical_orient[idx], self.pose[idx])


@dataclass
class CompletionOutput:
    """Completed pieces in their local frames: transl (B, M, 3) pelvis, yaw (B, M) radians,
    canonical_orient (B, M, 6) heading-free root orientation, pose (B, M, D); 6D re-orthonormalised."""

    transl: Tensor
    yaw: Tensor
    canonical_orient: Tensor
    pose: Tensor

    def global_orient(self) -> Tensor:
        """(B, M, 6) local root orientation Rz(yaw) · canonical."""
        b, m = self.yaw.shape
        return with_heading(self.canonical_orient.reshape(b * m, 6), self.yaw.reshape(b * m)).reshape(b, m, 6)


# ---- building blocks -----------------------------------------------------------------------------------------


def sinusoidal_encoding(length: int, dim: int) -> Tensor:
    """(length, dim) sinusoidal positional encoding of time steps 0 … length − 1 (Vaswani et al.)."""
    pos = torch.arange(length, dtype=torch.float32)[:, None]
    div = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
    pe = torch.zeros(length, dim)
    pe[:, 0::2] = torch.sin(pos * div)
    pe[:, 1::2] = torch.cos(pos * div[: dim // 2])
    return pe


def reorthonormalise(sixd: Tensor) -> Tensor:
    """(..., 6k) 6D codes mapped onto exact rotations (Gram–Schmidt per 6D block)."""
    shape = sixd.shape
    return rotmat_to_6d(sixd_to_rotmat(sixd.reshape(*shape[:-1], -1, 6))).reshape(shape)


class PointNet(nn.Module):
    """Shared per-point MLP 3 → 64 → 128, max-pooled, then 128 → width → width: (B, N, 3) -> (B, width).

    (PointNet's per-point 1024 features are cut to 128: the points of one piece are a few hundred.)"""

    def __init__(self, width: int, point_features: int = 128) -> None:
        super().__init__()
        self.point = nn.Sequential(nn.Linear(3, 64), nn.ReLU(), nn.Linear(64, point_features))
        self.head = nn.Sequential(nn.Linear(point_features, width), nn.ReLU(), nn.Linear(width, width))

    def forward(self, points: Tensor) -> Tensor:
        return self.head(self.point(points).amax(dim=1))


class AnchorEncoder(nn.Module):
    """Two fully connected layers (supplement): anchor vector (B, in_dim) -> token (B, width)."""

    def __init__(self, in_dim: int, width: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(in_dim, width), nn.GELU(), nn.Linear(width, width))

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


def to_patches(x: Tensor, patch: int) -> Tensor:
    """(B, M, C) -> (B, M / patch, patch · C): consecutive frames side by side."""
    b, m, c = x.shape
    return x.reshape(b, m // patch, patch * c)


class SequenceCVAE(nn.Module):
    """ACTOR-style Transformer CVAE over M frames of `x_dim` features (normalised units in and out).

    Each token covers `patch` consecutive frames (M / patch tokens): the encoder embeds them with one
    linear layer and the decoder's output layer emits them together. `patch` = 1 is ACTOR's one token
    per frame; larger patches divide the cost of every Transformer layer by about `patch`.
    """

    def __init__(self, x_dim: int, frames: int, width: int, layers: int, heads: int, ff: int, latent: int,
                 dropout: float, patch: int = 1) -> None:
        super().__init__()
        self.frames, self.latent, self.patch, self.x_dim = frames, latent, patch, x_dim
        self.tokens = frames // patch
        self.x_embed = nn.Linear(patch * x_dim, width)
        self.dist_tokens = nn.Parameter(torch.randn(2, width) * 0.02)  # μ and Σ tokens
        enc = nn.TransformerEncoderLayer(width, heads, ff, dropout, activation="gelu", batch_first=True,
                                         norm_first=True)
        self.encoder = nn.TransformerEncoder(enc, layers, norm=nn.LayerNorm(width), enable_nested_tensor=False)
        self.to_mu = nn.Linear(width, latent)
        self.to_logvar = nn.Linear(width, latent)
        self.z_embed = nn.Linear(latent, width)
        dec = nn.TransformerDecoderLayer(width, heads, ff, dropout, activation="gelu", batch_first=True,
                                         norm_first=True)
        self.decoder = nn.TransformerDecoder(dec, layers, norm=nn.LayerNorm(width))
        self.out = nn.Linear(width, patch * x_dim)
        nn.init.zeros_(self.out.weight)  # the residual starts at zero: the decoder starts from its baseline
        nn.init.zeros_(self.out.bias)
        self.register_buffer("pe", sinusoidal_encoding(self.tokens, width), persistent=False)

    def encode(self, x: Tensor, query_add: Tensor, cond_tokens: Tensor) -> tuple[Tensor, Tensor]:
        """(μ, log σ²), each (B, latent), of x (B, M, x_dim) given the path encoding (B, M / patch, W) and
        the condition tokens (B, K, W)."""
        b = x.shape[0]
        h = self.x_embed(to_patches(x, self.patch)) + self.pe + query_add
        tokens = torch.cat([self.dist_tokens.expand(b, 2, -1), cond_tokens, h], 1)
        out = self.encoder(tokens)
        return self.to_mu(out[:, 0]), self.to_logvar(out[:, 1]).clamp(-10.0, 10.0)

    def decode(self, z: Tensor, query_add: Tensor, memory: Tensor, prefix: Tensor, suffix: Tensor) -> Tensor:
        """(B, M, x_dim) from latents z (B, latent): queries = [prefix; PE + query_add; suffix], memory =
        [z token; memory (B, K, W)]."""
        queries = torch.cat([prefix, self.pe + query_add, suffix], 1)
        mem = torch.cat([self.z_embed(z)[:, None], memory], 1)
        out = self.decoder(queries, mem)
        p = prefix.shape[1]
        y = self.out(out[:, p:p + self.tokens])
        return y.reshape(y.shape[0], self.frames, self.x_dim)


def _unit(v: Tensor) -> Tensor:
    return v / v.norm(dim=-1, keepdim=True).clamp_min(1e-6)


class MotionCompletion(nn.Module):
    """Path Refiner + Motion Synthesizer; `loss` trains both end to end, `sample` completes pieces.

    Constructor arguments are JSON-able (they go into the checkpoint). `layers` Transformer layers in
    each encoder and decoder (the paper uses 8), over tokens of `patch` frames. Parameters are
    initialised from `init_seed` without touching the global RNG.
    """

    def __init__(self, pose_dim: int, actions: Sequence[str] = ANCHOR_ACTIONS, frames: int = 60, width: int = WIDTH,
                 layers: int = 2, heads: int = 4, ff: int = 512, latent: int = LATENT, dropout: float = 0.1,
                 patch: int = 3, init_seed: int = 0) -> None:
        super().__init__()
        if frames < 4 or pose_dim < 6 or pose_dim % 6 or width % heads or layers < 1 or patch < 1 or frames % patch:
            raise ConfigError(f"MotionCompletion: frames={frames} >= 4 and divisible by patch={patch}, "
                              f"pose_dim={pose_dim} a multiple of 6, width={width} divisible by heads={heads}, "
                              f"layers={layers} >= 1")
        self.pose_dim, self.actions, self.frames = int(pose_dim), tuple(actions), int(frames)
        self.width, self.latent, self.patch = int(width), int(latent), int(patch)
        self._init_kwargs = {"pose_dim": int(pose_dim), "actions": list(self.actions), "frames": int(frames),
                             "width": int(width), "layers": int(layers), "heads": int(heads), "ff": int(ff),
                             "latent": int(latent), "dropout": float(dropout), "patch": int(patch),
                             "init_seed": int(init_seed)}
        a = len(self.actions)
        anchor_dim = pose_dim + 6 + 3 + 2 + a
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(init_seed))
            self.refiner_scene = PointNet(width)
            self.refiner_anchor = AnchorEncoder(anchor_dim, width)
            self.refiner_roles = nn.Parameter(torch.randn(3, width) * 0.02)  # scene, start, end
            self.plan_embed = nn.Linear(4 * patch, width)
            self.refiner = SequenceCVAE(5, frames, width, layers, heads, ff, latent, dropout, patch)
            self.synth_scene = PointNet(width)
            self.synth_anchor = AnchorEncoder(anchor_dim, width)
            self.synth_roles = nn.Parameter(torch.randn(3, width) * 0.02)
            self.path_embed = nn.Linear(5 * patch, width)
            self.synth = SequenceCVAE(pose_dim + 6, frames, width, layers, heads, ff, latent, dropout, patch)
        self.register_buffer("transl_mean", torch.zeros(3))
        self.register_buffer("transl_std", torch.ones(3))
        self.register_buffer("motion_mean", torch.zeros(pose_dim + 6))
        self.register_buffer("motion_std", torch.ones(pose_dim + 6))
        self.register_buffer("scene_mean", torch.zeros(3))
        self.register_buffer("scene_std", torch.ones(3))

    # ---- normalisation ---------------------------------------------------------------------------------

    @torch.no_grad()
    def set_normalisation(self, target: CompletionTarget, scene: Tensor | None = None) -> None:
        """Mean / std buffers from training clips: pelvis positions, pose code + canonical orientation, and
        (optionally) scene points (the EMPTY_POINT fallback is left out)."""
        t = target.transl.reshape(-1, 3).float()
        self.transl_mean.copy_(t.mean(0))
        self.transl_std.copy_(t.std(0).clamp_min(TRANSL_STD_MIN))
        mo = torch.cat([target.pose, target.canonical_orient], -1).reshape(-1, self.pose_dim + 6).float()
        self.motion_mean.copy_(mo.mean(0))
        self.motion_std.copy_(mo.std(0).clamp_min(MOTION_STD_MIN))
        if scene is not None:
            p = scene.reshape(-1, 3).float()
            p = p[(p - torch.tensor(EMPTY_POINT)).abs().sum(-1) > 1e-6]
            if len(p) > 1:
                self.scene_mean.copy_(p.mean(0))
                self.scene_std.copy_(p.std(0).clamp_min(SCENE_STD_MIN))

    def static_features(self) -> Tensor:
        """`(D + 6,)` bool: the pose code and orientation features the training clips (next to) never vary:
        their std was raised to the floor `MOTION_STD_MIN`, about 0.6 degrees (a checkpoint stores it in
        float16: 0.0100021)."""
        return self.motion_std <= MOTION_STD_MIN * (1 + 1e-3)

    def static_pose_features(self) -> Tensor:
        """`(D,)` bool: the pose code features the training clips do not vary (a rig's twist and helper bones,
        a knee's off-hinge components): what the motion optimiser holds (`optimize_sequence(held_pose=...)`)."""
        return self.static_features()[:self.pose_dim]

    def _norm_transl(self, t: Tensor) -> Tensor:
        return (t - self.transl_mean) / self.transl_std

    def _path_features(self, transl: Tensor, cos_sin: Tensor) -> Tensor:
        """(B, M, 5): normalised pelvis xyz and unit (cos φ, sin φ)."""
        return torch.cat([self._norm_transl(transl), _unit(cos_sin)], -1)

    def _path_from_features(self, f: Tensor) -> tuple[Tensor, Tensor]:
        """(transl (B, M, 3), yaw (B, M)) from path features."""
        return f[..., :3] * self.transl_std + self.transl_mean, torch.atan2(f[..., 4], f[..., 3])

    def _motion_features(self, pose: Tensor, orient: Tensor) -> Tensor:
        return (torch.cat([pose, orient], -1) - self.motion_mean) / self.motion_std

    def _plan_features(self, planned: Tensor) -> Tensor:
        xy = (planned[..., :2] - self.transl_mean[:2]) / self.transl_std[:2]
        return torch.cat([xy, _unit(planned[..., 2:4])], -1)

    def _anchor_vectors(self, cond: CompletionCondition) -> tuple[Tensor, Tensor]:
        y0, y1 = cond.yaws()
        out = []
        for pose, orient, transl, yaw, action in ((cond.start_pose, cond.start_orient, cond.start_transl, y0,
                                                   cond.start_action),
                                                  (cond.end_pose, cond.end_orient, cond.end_transl, y1,
                                                   cond.end_action)):
            out.append(torch.cat([self._motion_features(pose, orient), self._norm_transl(transl),
                                  torch.stack([torch.cos(yaw), torch.sin(yaw)], -1), action.float()], -1))
        return out[0], out[1]

    def _tokens(self, cond: CompletionCondition, scene_net: PointNet, anchor_net: AnchorEncoder,
                roles: Tensor) -> Tensor:
        """(B, 3, W): scene token, start-anchor token, end-anchor token."""
        scene = scene_net((cond.scene.float() - self.scene_mean) / self.scene_std)
        a0, a1 = self._anchor_vectors(cond)
        return torch.stack([scene, anchor_net(a0), anchor_net(a1)], 1) + roles

    def _check(self, cond: CompletionCondition) -> None:
        b, m = cond.batch, self.frames
        want = {"start_pose": (b, self.pose_dim), "end_pose": (b, self.pose_dim), "start_orient": (b, 6),
                "end_orient": (b, 6), "start_transl": (b, 3), "end_transl": (b, 3),
                "start_action": (b, len(self.actions)), "end_action": (b, len(self.actions)), "planned": (b, m, 4)}
        for name, shape in want.items():
            got = tuple(getattr(cond, name).shape)
            if got != shape:
                raise ConfigError(f"CompletionCondition.{name} has shape {got}, expected {shape}")
        if cond.scene.dim() != 3 or cond.scene.shape[0] != b or cond.scene.shape[2] != 3:
            raise ConfigError(f"CompletionCondition.scene has shape {tuple(cond.scene.shape)}, expected ({b}, N, 3)")

    # ---- the two networks ----------------------------------------------------------------------------

    def _refiner_parts(self, cond: CompletionCondition) -> tuple[Tensor, Tensor]:
        add = self.plan_embed(to_patches(self._plan_features(cond.planned), self.patch))
        return add, self._tokens(cond, self.refiner_scene, self.refiner_anchor, self.refiner_roles)

    def _synth_parts(self, cond: CompletionCondition, path: Tensor) -> tuple[Tensor, Tensor]:
        add = self.path_embed(to_patches(path, self.patch))
        return add, self._tokens(cond, self.synth_scene, self.synth_anchor, self.synth_roles)

    @staticmethod
    def _decode(net: SequenceCVAE, z: Tensor, add: Tensor, tokens: Tensor, base: Tensor) -> Tensor:
        """Features (B, M, ·) = `base` + the decoder's residual."""
        return base + net.decode(z, add, tokens[:, :1], tokens[:, 1:2], tokens[:, 2:3])

    def _ramp(self, like: Tensor) -> Tensor:
        """(1, M, 1) weights 0 … 1 of the end anchor along the piece."""
        return torch.linspace(0.0, 1.0, self.frames, dtype=like.dtype, device=like.device)[None, :, None]

    def path_baseline(self, cond: CompletionCondition) -> tuple[Tensor, Tensor]:
        """The trajectory the Path Refiner predicts a residual to: (transl (B, M, 3), yaw (B, M)) = the planned
        x, y, the pelvis height linear between the anchors' and the yaw turning linearly (shorter arc) from
        the start anchor's to the end anchor's."""
        u = self._ramp(cond.planned)
        z = cond.start_transl[:, None, 2:3] * (1 - u) + cond.end_transl[:, None, 2:3] * u
        y0, y1 = cond.yaws()
        turn = torch.atan2(torch.sin(y1 - y0), torch.cos(y1 - y0))
        return torch.cat([cond.planned[..., :2], z], -1), y0[:, None] + u[..., 0] * turn[:, None]

    def _path_base_features(self, cond: CompletionCondition) -> Tensor:
        transl, yaw = self.path_baseline(cond)
        return self._path_features(transl.float(), torch.stack([torch.cos(yaw), torch.sin(yaw)], -1).float())

    def _motion_base_features(self, cond: CompletionCondition) -> Tensor:
        """(B, M, D + 6): the anchors' normalised pose code and canonical orientation, blended linearly."""
        a = self._motion_features(cond.start_pose.float(), cond.start_orient.float())[:, None]
        b = self._motion_features(cond.end_pose.float(), cond.end_orient.float())[:, None]
        u = self._ramp(a)
        return a * (1 - u) + b * u

    def _outputs(self, path: Tensor, motion: Tensor) -> CompletionOutput:
        transl, yaw = self._path_from_features(path)
        # a feature the training clips do not vary (a rig's twist and helper bones) comes out at its training
        # value: the network cannot know better, and its output there is noise of the std floor (1-2 degrees)
        mo = torch.where(self.static_features(), self.motion_mean, motion * self.motion_std + self.motion_mean)
        return CompletionOutput(transl=transl, yaw=yaw, canonical_orient=reorthonormalise(mo[..., self.pose_dim:]),
                                pose=reorthonormalise(mo[..., :self.pose_dim]))

    def _target_features(self, target: CompletionTarget) -> tuple[Tensor, Tensor]:
        yaw = target.yaw.float()
        path = self._path_features(target.transl.float(), torch.stack([torch.cos(yaw), torch.sin(yaw)], -1))
        return path, self._motion_features(target.pose.float(), target.canonical_orient.float())

    def loss(self, cond: CompletionCondition, target: CompletionTarget, generator: torch.Generator | None = None,
             kl_weight: float = 1e-3, vel_weight: float = 1.0) -> tuple[Tensor, dict[str, float]]:
        """Training loss of both CVAEs, end to end: the Motion Synthesizer is conditioned on the Path
        Refiner's reconstruction (gradients flow through it).

        Reconstruction: MSE of normalised pelvis xyz + MSE of (cos φ, sin φ) for the path, MSE of the
        normalised pose code and canonical orientation for the motion; `vel_weight` × MSE of their frame
        to frame differences (× M, so it is on the scale of a per-second velocity); `kl_weight` × the KL
        of each CVAE (summed over the latent). Returns (loss, parts as floats)."""
        self._check(cond)
        x_path, x_motion = self._target_features(target)
        base_path, base_motion = self._path_base_features(cond), self._motion_base_features(cond)
        plan_add, r_tok = self._refiner_parts(cond)
        mu_p, lv_p = self.refiner.encode(x_path - base_path, plan_add, r_tok)
        rec_path = self._decode(self.refiner, reparameterise(mu_p, lv_p, generator), plan_add, r_tok, base_path)
        path_cond = torch.cat([rec_path[..., :3], _unit(rec_path[..., 3:5])], -1)
        path_add, s_tok = self._synth_parts(cond, path_cond)
        mu_m, lv_m = self.synth.encode(x_motion - base_motion, path_add, s_tok)
        rec_motion = self._decode(self.synth, reparameterise(mu_m, lv_m, generator), path_add, s_tok, base_motion)

        m = self.frames
        path_pos = ((rec_path[..., :3] - x_path[..., :3]) ** 2).mean()
        path_yaw = ((rec_path[..., 3:5] - x_path[..., 3:5]) ** 2).mean()
        motion = ((rec_motion - x_motion) ** 2).mean()
        vel = lambda a, b: (((a[:, 1:] - a[:, :-1]) - (b[:, 1:] - b[:, :-1])) ** 2).mean() * m  # noqa: E731
        path_vel, motion_vel = vel(rec_path, x_path), vel(rec_motion, x_motion)
        kl_p, kl_m = kl_to_standard_normal(mu_p, lv_p), kl_to_standard_normal(mu_m, lv_m)
        total = path_pos + path_yaw + motion + vel_weight * (path_vel + motion_vel) + kl_weight * (kl_p + kl_m)
        parts = {"loss": total.item(), "path_pos": path_pos.item(), "path_yaw": path_yaw.item(),
                 "motion": motion.item(), "path_vel": path_vel.item(), "motion_vel": motion_vel.item(),
                 "kl_path": kl_p.item(), "kl_motion": kl_m.item()}
        return total, parts

    @torch.no_grad()
    def reconstruct(self, cond: CompletionCondition, target: CompletionTarget) -> CompletionOutput:
        """Decode the posterior means of a ground-truth clip (for reconstruction metrics); eval mode."""
        was = self.training
        self.eval()
        try:
            self._check(cond)
            x_path, x_motion = self._target_features(target)
            base_path, base_motion = self._path_base_features(cond), self._motion_base_features(cond)
            plan_add, r_tok = self._refiner_parts(cond)
            mu_p, _ = self.refiner.encode(x_path - base_path, plan_add, r_tok)
            path = self._decode(self.refiner, mu_p, plan_add, r_tok, base_path)
            path = torch.cat([path[..., :3], _unit(path[..., 3:5])], -1)
            path_add, s_tok = self._synth_parts(cond, path)
            mu_m, _ = self.synth.encode(x_motion - base_motion, path_add, s_tok)
            return self._outputs(path, self._decode(self.synth, mu_m, path_add, s_tok, base_motion))
        finally:
            self.train(was)

    def planned_trajectory(self, cond: CompletionCondition) -> tuple[Tensor, Tensor]:
        """The "Ours*" trajectory: (transl (B, M, 3), yaw (B, M)) = the planned x, y and φ, with the pelvis
        height linear from the start anchor's to the end anchor's."""
        u = torch.linspace(0.0, 1.0, self.frames, dtype=cond.planned.dtype, device=cond.planned.device)
        z = cond.start_transl[:, 2:3] * (1 - u) + cond.end_transl[:, 2:3] * u
        transl = torch.cat([cond.planned[..., :2], z[..., None]], -1)
        return transl, torch.atan2(cond.planned[..., 3], cond.planned[..., 2])

    @torch.no_grad()
    def sample(self, cond: CompletionCondition, generator: torch.Generator, path_refiner: bool = True,
               snap_ends: bool = False) -> CompletionOutput:
        """Complete B pieces: one path latent and one motion latent per piece, from `generator` (both are
        always drawn, so a seed gives the same motion latent with and without the refiner). Eval mode.

        `path_refiner=False` ("Ours*"): the trajectory is `planned_trajectory` and only the Motion
        Synthesizer runs. `snap_ends` (refiner only): shift the refined pelvis path and yaw by a linear
        ramp so that the first and last frames sit exactly on the anchors (before the synthesizer)."""
        was = self.training
        self.eval()
        try:
            self._check(cond)
            b = cond.batch
            z_path = prior_latents(b, self.latent, generator)
            z_motion = prior_latents(b, self.latent, generator)
            if path_refiner:
                plan_add, r_tok = self._refiner_parts(cond)
                transl, yaw = self._path_from_features(self._decode(self.refiner, z_path, plan_add, r_tok,
                                                                    self._path_base_features(cond)))
                if snap_ends:
                    transl, yaw = self._snap(cond, transl, yaw)
            else:
                transl, yaw = self.planned_trajectory(cond)
            path = self._path_features(transl.float(), torch.stack([torch.cos(yaw), torch.sin(yaw)], -1).float())
            path_add, s_tok = self._synth_parts(cond, path)
            out = self._outputs(path, self._decode(self.synth, z_motion, path_add, s_tok,
                                                   self._motion_base_features(cond)))
            if not path_refiner:  # exactly the planned trajectory, not its normalisation round trip
                out = CompletionOutput(transl.float(), yaw.float(), out.canonical_orient, out.pose)
            return out
        finally:
            self.train(was)

    def _snap(self, cond: CompletionCondition, transl: Tensor, yaw: Tensor) -> tuple[Tensor, Tensor]:
        u = torch.linspace(0.0, 1.0, self.frames, dtype=transl.dtype)[None, :, None]
        d0 = cond.start_transl[:, None].to(transl.dtype) - transl[:, :1]
        d1 = cond.end_transl[:, None].to(transl.dtype) - transl[:, -1:]
        transl = transl + d0 * (1 - u) + d1 * u
        y0, y1 = cond.yaws()
        e0 = torch.atan2(torch.sin(y0 - yaw[:, 0]), torch.cos(y0 - yaw[:, 0]))[:, None]
        e1 = torch.atan2(torch.sin(y1 - yaw[:, -1]), torch.cos(y1 - yaw[:, -1]))[:, None]
        return transl, yaw + e0 * (1 - u[..., 0]) + e1 * u[..., 0]

    def init_kwargs(self) -> dict:
        """The constructor arguments (JSON-able) that rebuild this model for `load_state_dict`."""
        return dict(self._init_kwargs)
