"""THOMAS configuration: frozen dataclasses, one per component, every field with its unit.

The defaults are the paper's decoder settings (192 m range, 8 m coarse grid, refinement factor
4, (N1, N2) = (16, 64), 0.5 m final resolution, Gaussian target sigma 2 m, K = 6 samples,
L = 6 scene modes) with the encoder widths scaled down for CPU training (D = 64 instead of
the paper's larger encoder).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from predictors.common.encoder import EncoderConfig
from predictors.common.features import FeatureConfig
from thomas_env.errors import CheckpointError, ConfigError


@dataclass(frozen=True)
class DecoderConfig:
    """Hierarchical heatmap decoder (THOMAS "Hierarchical grid decoder").

    Attributes:
        range_m: W, side of the square output range centred on the agent [m]; the grid is in
            the agent's frame (+x along its current heading).
        coarse_res: R0, resolution of the first, dense level [m].
        factor: f, refinement factor per level (each refined cell becomes f x f cells).
        refine: (N1, N2, ...), cells refined at each iteration (the paper's (16, 64); the
            appendix sweeps the last one from 2 to 128). The final resolution is
            ``coarse_res / factor ** len(refine)``.
        hidden: width of the grid-point features.
        heads: heads of the point-to-lane cross-attention.
        attn_layers: cross-attention layers to the lane features (2 in the paper).
        target_sigma: standard deviation of the Gaussian target around the true endpoint [m].
        focal_reduction: ``"mean"`` (the appendix's ``1/P`` sum over the P points of a level)
            or ``"sum"`` (no ``1/P``: one positive per level, so the heatmap loss is O(1) like
            the metre-scale trajectory loss).
        dense_chunk: points per chunk in the dense decoder variant [points].
        train_refine: refinement counts used in training (None: ``refine``). The cell
            holding the logged endpoint is always among the refined ones in training, so a
            smaller last count still trains the finest level around the truth and the best
            competing cells, at a fraction of the cost (the finest level is 55 % of the
            points with the paper's counts).
        fourier_bands: octaves of sin/cos features of the point coordinates.
        anchor_scale: normaliser of a point's offset from each anchor [m] (see
            :mod:`predictors.thomas.layers`).
        learned_anchors: anchors regressed from the agent encoding, besides the
            constant-velocity endpoint.
        lane_geometry: also feed each point's distance, signed lateral offset and direction
            relative to the nearest segment of the agent's local lane context.
    """

    range_m: float = 192.0  # [m]
    coarse_res: float = 8.0  # [m]
    factor: int = 4
    refine: tuple[int, ...] = (16, 64)
    hidden: int = 32
    heads: int = 1
    attn_layers: int = 2
    target_sigma: float = 2.0  # [m]
    focal_reduction: str = "sum"
    dense_chunk: int = 16384  # [points]
    train_refine: tuple[int, ...] | None = None
    fourier_bands: int = 5
    anchor_scale: float = 20.0  # [m]
    learned_anchors: int = 0
    lane_geometry: bool = True

    def __post_init__(self) -> None:
        n0 = self.range_m / self.coarse_res
        if abs(n0 - round(n0)) > 1e-9 or n0 < 1:
            raise ConfigError(f"range_m {self.range_m} must be a multiple of coarse_res "
                              f"{self.coarse_res}")
        if self.factor < 1:
            raise ConfigError(f"factor must be >= 1, got {self.factor}")
        if self.focal_reduction not in ("mean", "sum"):
            raise ConfigError(f"focal_reduction must be 'mean' or 'sum', "
                              f"got {self.focal_reduction!r}")
        if self.train_refine is not None and len(self.train_refine) != len(self.refine):
            raise ConfigError(f"train_refine {self.train_refine} needs {len(self.refine)} "
                              "counts, like refine")
        prev = self.cells_per_side(0) ** 2
        for i, n in enumerate(self.refine):
            if n < 1 or n > prev:
                raise ConfigError(f"refine[{i}] = {n} must be in [1, {prev}] (cells available "
                                  "at the previous level)")
            prev = n * self.factor**2

    @property
    def levels(self) -> int:
        return len(self.refine) + 1

    def resolution(self, level: int) -> float:
        """Cell size of ``level`` [m]."""
        return self.coarse_res / self.factor**level

    def cells_per_side(self, level: int) -> int:
        return int(round(self.range_m / self.resolution(level)))

    @property
    def final_resolution(self) -> float:
        return self.resolution(self.levels - 1)

    def points_per_level(self, refine: tuple[int, ...] | None = None) -> tuple[int, ...]:
        """Points evaluated at each level per agent."""
        refine = self.refine if refine is None else tuple(refine)
        return (self.cells_per_side(0) ** 2, *(n * self.factor**2 for n in refine))

    def points_evaluated(self, refine: tuple[int, ...] | None = None) -> int:
        """Grid points scored per agent: ``(W/R0)^2 + sum_i N_i f^2`` (1,856 by default)."""
        return int(sum(self.points_per_level(refine)))

    @property
    def dense_points(self) -> int:
        """Points of the full final-resolution grid: ``(W/R_final)^2`` (147,456 by default)."""
        return self.cells_per_side(self.levels - 1) ** 2


@dataclass(frozen=True)
class SamplerConfig:
    """Endpoint sampling by miss-rate optimisation (HOME / GOHOME, THOMAS "Full trajectory
    generation").

    Attributes:
        k: K, endpoints per agent.
        area: miss area, ``"box"`` (INTERACTION: lateral half-width ``lateral``, longitudinal
            half-length the INTERACTION threshold at the agent's current speed, oriented along
            its current heading) or ``"disk"`` (radius ``radius``, Argoverse-style).
        lateral: half-width of the box across the heading [m].
        radius: disk radius [m].
        max_cells: cells kept for the area sums (the highest-probability ones) [cells].
        max_candidates: cells tried as endpoint centres (the highest-probability ones; the
            best remaining cell is always tried too) [cells].
        unrefined_mass: mass of hierarchy cells that were not refined, ``"pixel"`` (their
            value, as one final-resolution pixel) or ``"area"`` (value times area); see
            :meth:`predictors.thomas.model.Heatmap.final_cells`.
    """

    k: int = 6
    area: str = "box"
    lateral: float = 1.0  # [m]
    radius: float = 2.0  # [m]
    max_cells: int = 384  # [cells]
    max_candidates: int = 64  # [cells]
    unrefined_mass: str = "pixel"

    def __post_init__(self) -> None:
        if self.unrefined_mass not in ("pixel", "area"):
            raise ConfigError(f"unrefined_mass must be 'pixel' or 'area', "
                              f"got {self.unrefined_mass!r}")
        if self.area not in ("box", "disk"):
            raise ConfigError(f"sampler area must be 'box' or 'disk', got {self.area!r}")
        if self.k < 1:
            raise ConfigError(f"k must be >= 1, got {self.k}")


@dataclass(frozen=True)
class RecombinationConfig:
    """Scene-mode recombination (THOMAS "Modality recombination").

    Attributes:
        modes: L, learned scene-mode embeddings (joint output modes).
        hidden: width of scene/agent mode vectors.
        heads: cross-attention heads.
        layers: cross-attention layers from scene modes to agent modes.
        hard: at inference, pick for each scene mode and agent the single best-matching sample
            (argmax of the matching scores) instead of the softmax-weighted combination used in
            training (the paper's soft argmax; default).
        detach_encoding: train recombination on a detached copy of the agent encoding (the
            "stored" encoding), so its loss does not reshape the shared encoder.
        rank_prior: initial value of the learned score bias favouring sample rank l in scene
            mode l (0: no preference at initialisation).
    """

    modes: int = 6
    hidden: int = 64
    heads: int = 4
    layers: int = 2
    hard: bool = False
    detach_encoding: bool = True
    rank_prior: float = 4.0


@dataclass(frozen=True)
class LossConfig:
    """Weights of the training objective (sum of the terms).

    Attributes:
        heatmap: focal loss summed over the levels.
        trajectory: mean displacement [m] of the trajectory MLP fed ground-truth endpoints.
        recombination: scene-level minSFDE [m] (winner takes all over the L modes).
        mode_score: cross-entropy of the scene-mode scores against the winning mode.
        anchor: winner-takes-all L1 distance [m] of the learned decoder anchors.
    """

    heatmap: float = 1.0
    trajectory: float = 1.0
    recombination: float = 1.0
    mode_score: float = 0.2
    anchor: float = 0.2


@dataclass(frozen=True)
class ThomasConfig:
    """Everything that defines a THOMAS model (stored in its checkpoint).

    Attributes:
        features: input features.
        encoder: scene encoder sizes.
        decoder: heatmap decoder.
        sampler: endpoint sampling.
        recombination: scene-mode recombination.
        loss: training loss weights.
        traj_hidden: width of the trajectory MLP.
        max_agents: most present agents encoded together at inference; larger scenes are
            split or refused (``ThomasPredictor(oversize=...)``) [agents].
    """

    features: FeatureConfig = field(default_factory=FeatureConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    decoder: DecoderConfig = field(default_factory=DecoderConfig)
    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    recombination: RecombinationConfig = field(default_factory=RecombinationConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    traj_hidden: int = 128
    max_agents: int = 128  # [agents]

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(d: dict) -> ThomasConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`CheckpointError`."""
        subs = {
            "features": FeatureConfig,
            "encoder": EncoderConfig,
            "decoder": DecoderConfig,
            "sampler": SamplerConfig,
            "recombination": RecombinationConfig,
            "loss": LossConfig,
        }
        kw = {}
        names = {f.name for f in dataclasses.fields(ThomasConfig)}
        for key, value in d.items():
            if key not in names:
                raise CheckpointError(f"config key {key!r} is not a ThomasConfig field")
            if key in subs:
                cls = subs[key]
                own = {f.name for f in dataclasses.fields(cls)}
                bad = [k for k in value if k not in own]
                if bad:
                    raise CheckpointError(f"config key {key}.{bad[0]!r} is not a "
                                          f"{cls.__name__} field")
                vals = {k: tuple(v) if isinstance(v, list) else v for k, v in value.items()}
                kw[key] = cls(**vals)
            else:
                kw[key] = value
        return ThomasConfig(**kw)

    def replace(self, **sections) -> ThomasConfig:
        """Copy with fields of sub-configs replaced: ``cfg.replace(decoder={"refine": (8, 32)})``."""
        kw = {}
        for key, value in sections.items():
            cur = getattr(self, key)
            if isinstance(value, dict) and dataclasses.is_dataclass(cur):
                kw[key] = dataclasses.replace(cur, **value)
            else:
                kw[key] = value
        return dataclasses.replace(self, **kw)
