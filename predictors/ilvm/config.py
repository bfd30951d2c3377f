"""ILVM configuration (frozen dataclasses, stored in the checkpoint)."""

from __future__ import annotations

from dataclasses import dataclass, field

from predictors.common.encoder import EncoderConfig
from predictors.common.features import FeatureConfig
from thomas_env.errors import ConfigError


@dataclass(frozen=True)
class ILVMConfig:
    """Implicit latent variable model adapted as in the THOMAS appendix.

    Attributes:
        features: input features (as THOMAS).
        encoder: sizes of the GOHOME/THOMAS encoders (prior trunk and posterior trunk).
        latent: Z, latent dimensions per agent.
        interaction_layers: Agents2Agents layers of the posterior and decoder scene
            interaction modules (the prior's are the encoder's own).
        samples: K joint samples drawn from the prior at inference (= scene modes).
        beta: weight of the KL term (the appendix's beta = 1).
        reconstruction: ``"trajectory"`` (default, ILVM's own loss: Huber loss summed over the
            T future steps and both coordinates of the decoded trajectory, i.e. the trajectory
            MLP applied to the decoded endpoint, averaged over agents) or ``"endpoint"`` (the
            Euclidean endpoint error only). With ``"endpoint"`` and beta = 1 the KL term
            dominates and the posterior collapses on the bundled data (training KL ~1e-3 nats
            after two epochs: the K samples become identical), so the default follows ILVM.
        huber_delta: threshold of the Huber loss [m].
        future_points: logged future points the posterior reads, evenly spaced and ending at
            the horizon [points].
        logvar_min: lower clamp of the predicted log-variances (numerical floor).
        logvar_max: upper clamp of the predicted log-variances.
        head_hidden: width of the endpoint head.
        traj_hidden: width of the trajectory MLP.
        residual_scale: endpoint head outputs are multiplied by this [m] and added to the
            constant-velocity endpoint.
        trajectory_weight: weight of the trajectory-MLP loss.
        sample_seed: seed of the fixed standard-normal draws used at inference (one per
            sample, agent slot and latent dimension), so predictions are deterministic and do
            not depend on how scenes are batched.
        max_agents: most present agents per forward pass; larger scenes are split or refused
            [agents].
    """

    features: FeatureConfig = field(default_factory=FeatureConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    latent: int = 16
    interaction_layers: int = 2
    samples: int = 6
    beta: float = 1.0
    reconstruction: str = "trajectory"
    huber_delta: float = 1.0  # [m]
    future_points: int = 6  # [points]
    logvar_min: float = -8.0
    logvar_max: float = 6.0
    head_hidden: int = 128
    traj_hidden: int = 128
    residual_scale: float = 10.0  # [m]
    trajectory_weight: float = 1.0
    sample_seed: int = 0
    max_agents: int = 128  # [agents]

    def __post_init__(self) -> None:
        if self.latent < 1 or self.samples < 1:
            raise ConfigError(f"latent and samples must be >= 1, got {self.latent}, "
                              f"{self.samples}")
        if not 1 <= self.future_points <= self.features.future_steps:
            raise ConfigError(f"future_points must be in [1, {self.features.future_steps}], "
                              f"got {self.future_points}")
        if self.reconstruction not in ("trajectory", "endpoint"):
            raise ConfigError(f"reconstruction must be 'trajectory' or 'endpoint', got "
                              f"{self.reconstruction!r}")
        if self.beta < 0:
            raise ConfigError(f"beta must be >= 0, got {self.beta}")
