"""THOMAS configuration: frozen dataclasses, one per component, every field with its unit.

The defaults are the paper's decoder settings (192 m range, 8 m coarse grid, refinement factor
4, (N1, N2) = (16, 64), 0.5 m final resolution, Gaussian target sigma 2 m, K = 6 samples,
L = 6 scene modes) with the encoder widths scaled down for CPU training (D = 64 instead of
the paper's larger encoder).

Every field's type and range is checked when a config is built (in Python or from a
checkpoint's dict), before any tensor is allocated: the ``*_RULES`` tables below, with
:mod:`predictors.common.fields`; heads must divide their width, ``range_m`` must be a multiple
of ``coarse_res`` with at most :data:`MAX_COARSE_CELLS` coarse and :data:`MAX_FINAL_CELLS`
final cells per side, and each refinement count must fit in the previous level. A bad field
raises :class:`~predictors.common.fields.ConfigFieldError` naming it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from predictors.common.encoder import EncoderConfig
from predictors.common.features import FeatureConfig
from predictors.common.fields import (
    ConfigFieldError,
    Flag,
    Int,
    IntTuple,
    OneOf,
    Real,
    Section,
    check_fields,
    config_from_dict,
    field_error,
    heads_divide,
)
from thomas_env.datatypes import NUM_MODES

#: most coarse cells per side (the level-0 grid is scored densely for every agent)
MAX_COARSE_CELLS = 256
#: most final-resolution cells per side (bounds the dense decoder's grid)
MAX_FINAL_CELLS = 2048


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
        grid_origin: where the agent's current position lies on the grid. ``"corner"`` (the
            default, every shipped checkpoint): the square is centred on the agent, so with an
            even number of cells per side the agent sits on a cell corner and the nearest
            final cell centre is half a final cell away on both axes (0.35 m at 0.5 m): an
            agent that stands still gets an endpoint 0.35 m away. ``"agent"`` (not in the
            paper, which does not say): every level is shifted by half a final cell along
            +x and +y, so the agent's position is a final cell centre; the nesting of the
            levels is unchanged. A checkpoint records which one it was trained with.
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
    grid_origin: str = "corner"

    def __post_init__(self) -> None:
        check_fields(self, DECODER_RULES, (heads_divide("heads", "hidden"), _check_grid))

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

    @property
    def grid_low(self) -> float:
        """Agent-frame coordinate [m] of the grid's low edge on both axes: ``-W / 2``, plus
        half a final cell with ``grid_origin="agent"``."""
        shift = 0.5 * self.final_resolution if self.grid_origin == "agent" else 0.0
        return -self.range_m / 2 + shift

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

    k: int = NUM_MODES
    area: str = "box"
    lateral: float = 1.0  # [m]
    radius: float = 2.0  # [m]
    max_cells: int = 384  # [cells]
    max_candidates: int = 64  # [cells]
    unrefined_mass: str = "pixel"

    def __post_init__(self) -> None:
        check_fields(self, SAMPLER_RULES)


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

    modes: int = NUM_MODES
    hidden: int = 64
    heads: int = 4
    layers: int = 2
    hard: bool = False
    detach_encoding: bool = True
    rank_prior: float = 4.0

    def __post_init__(self) -> None:
        check_fields(self, RECOMBINATION_RULES, (heads_divide("heads", "hidden"),))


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

    def __post_init__(self) -> None:
        check_fields(self, LOSS_RULES)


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

    def __post_init__(self) -> None:
        check_fields(self, THOMAS_RULES)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(d: dict) -> ThomasConfig:
        """Inverse of :meth:`to_dict` (keys left out take their defaults).

        Raises:
            CheckpointError: an unknown key, or a field of the wrong type or out of its range
                (the message names the field path, e.g. ``encoder.hidden``, the value and the
                allowed range).
        """
        return config_from_dict(ThomasConfig, d)

    def replace(self, **sections) -> ThomasConfig:
        """Copy with fields of sub-configs replaced: ``cfg.replace(decoder={"refine": (8, 32)})``.

        Raises:
            ConfigFieldError: a bad field, named by its path (``decoder.refine``).
        """
        kw = {}
        for key, value in sections.items():
            cur = getattr(self, key)
            if isinstance(value, dict) and dataclasses.is_dataclass(cur):
                try:
                    kw[key] = dataclasses.replace(cur, **value)
                except ConfigFieldError as e:
                    raise e.under(key, type(self).__name__) from e
            else:
                kw[key] = value
        return dataclasses.replace(self, **kw)


def _check_grid(cfg: DecoderConfig) -> None:
    """The grid of a :class:`DecoderConfig`: ``range_m`` a multiple of ``coarse_res``, bounded
    coarse and final grids, refinement counts within the cells of the previous level."""
    n0 = cfg.range_m / cfg.coarse_res
    if abs(n0 - round(n0)) > 1e-9 or n0 < 1:
        raise field_error(cfg, "range_m", f"is not a multiple of coarse_res {cfg.coarse_res}",
                          "a multiple of coarse_res")
    if round(n0) > MAX_COARSE_CELLS:
        raise field_error(cfg, "coarse_res", f"gives {round(n0)} coarse cells per side",
                          f"at most {MAX_COARSE_CELLS} cells per side (range_m / coarse_res)")
    final = round(n0) * cfg.factor ** len(cfg.refine)
    if final > MAX_FINAL_CELLS:
        raise field_error(cfg, "refine", f"gives {final} final cells per side with factor "
                          f"{cfg.factor}", f"at most {MAX_FINAL_CELLS} cells per side "
                          "(range_m / coarse_res * factor ** len(refine))")
    for name in ("refine", "train_refine"):
        counts = getattr(cfg, name)
        if counts is None:
            continue
        if len(counts) != len(cfg.refine):
            raise field_error(cfg, name, f"has {len(counts)} counts, refine has "
                              f"{len(cfg.refine)}", "as many counts as refine")
        prev = round(n0) ** 2
        for i, n in enumerate(counts):
            if n > prev:
                raise field_error(cfg, name, f"refines {n} cells at level {i}, only {prev} "
                                  "exist there", f"{name}[{i}] in [1, {prev}] (cells available "
                                  "at the previous level)")
            prev = n * cfg.factor**2


#: type and range of every :class:`DecoderConfig` field (:mod:`predictors.common.fields`)
DECODER_RULES = {
    "range_m": Real(0.0, 2000.0, open_lo=True, unit="[m]"),
    "coarse_res": Real(0.0, 1000.0, open_lo=True, unit="[m]"),
    "factor": Int(1, 16),
    "refine": IntTuple(1, 1 << 20, max_len=6),
    "hidden": Int(1, 2048, "[features]"),
    "heads": Int(1, 64),
    "attn_layers": Int(0, 16),
    "target_sigma": Real(0.0, 100.0, open_lo=True, unit="[m]"),
    "focal_reduction": OneOf(("mean", "sum")),
    "dense_chunk": Int(1, 1 << 20, "[points]"),
    "train_refine": IntTuple(1, 1 << 20, max_len=6, optional=True),
    "fourier_bands": Int(0, 16),
    "anchor_scale": Real(0.0, 1e4, open_lo=True, unit="[m]"),
    "learned_anchors": Int(0, 64),
    "lane_geometry": Flag(),
    "grid_origin": OneOf(("corner", "agent")),
}

#: type and range of every :class:`SamplerConfig` field
SAMPLER_RULES = {
    "k": Int(1, 64),
    "area": OneOf(("box", "disk")),
    "lateral": Real(0.0, 100.0, open_lo=True, unit="[m]"),
    "radius": Real(0.0, 100.0, open_lo=True, unit="[m]"),
    "max_cells": Int(1, 8192, "[cells]"),
    "max_candidates": Int(1, 1024, "[cells]"),
    "unrefined_mass": OneOf(("pixel", "area")),
}

#: type and range of every :class:`RecombinationConfig` field
RECOMBINATION_RULES = {
    "modes": Int(1, 64),
    "hidden": Int(1, 2048, "[features]"),
    "heads": Int(1, 64),
    "layers": Int(0, 16),
    "hard": Flag(),
    "detach_encoding": Flag(),
    "rank_prior": Real(0.0, 100.0),
}

#: type and range of every :class:`LossConfig` field
LOSS_RULES = {name: Real(0.0, 1000.0) for name in
              ("heatmap", "trajectory", "recombination", "mode_score", "anchor")}

#: type and range of every :class:`ThomasConfig` field
THOMAS_RULES = {
    "features": Section(FeatureConfig),
    "encoder": Section(EncoderConfig),
    "decoder": Section(DecoderConfig),
    "sampler": Section(SamplerConfig),
    "recombination": Section(RecombinationConfig),
    "loss": Section(LossConfig),
    "traj_hidden": Int(1, 2048, "[features]"),
    "max_agents": Int(1, 1024, "[agents]"),
}
