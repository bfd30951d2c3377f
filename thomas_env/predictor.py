"""Predictor plugin API: base class, function factory, versioned registry, entry points.

A predictor turns a :class:`~thomas_env.datatypes.Snapshot` (every agent's history in the scene
frame, the lane graph, agent types and the agents to predict) into a
:class:`~thomas_env.datatypes.JointPrediction`. Ids are versioned strings (``thomas-v0``) bound
to lazy ``"module:attr"`` entry points, as Gymnasium registers environments::

    import thomas_env
    thomas_env.register_predictor("my-pred-v0", entry_point="my_pkg.pred:MyPredictor",
                                  trainer="my_pkg.train:train")
    p = thomas_env.make_predictor("my-pred-v0", horizon=30)

Every registration is a :class:`PredictorSpec` carrying the predictor's metadata: entry point,
default kwargs, description, trainer, default checkpoint and the paper tables it fills. The
built-ins are declared once, in :data:`BUILTINS`; ``thomas-env list``, ``thomas-env train``,
``thomas-env benchmark`` and the paper tables read the registry, never a list of their own.

Third-party packages can also declare, in their own ``pyproject.toml`` (found lazily, without
importing the plugin; the trainer group is optional)::

    [project.entry-points."thomas_env.predictors"]
    my-pred-v0 = "my_pkg.pred:MyPredictor"

    [project.entry-points."thomas_env.trainers"]
    my-pred-v0 = "my_pkg.train:train"
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from importlib import metadata

import numpy as np

from thomas_env.datatypes import JointPrediction, Snapshot
from thomas_env.errors import ConfigError, PredictorError

ENTRY_POINT_GROUP = "thomas_env.predictors"
#: entry points ``predictor-id = "module:function"``: trainers of entry-point plugins
TRAINER_ENTRY_POINT_GROUP = "thomas_env.trainers"
_ID_RE = re.compile(r"^(?:[\w.-]+/)?[A-Za-z0-9][\w.-]*-v\d+$")


class Predictor:
    """Base class of predictor plugins.

    Subclasses implement :meth:`predict`; :meth:`predict_batch` defaults to a loop and should be
    overridden by models that can batch scenes. ``name`` is set by :func:`make_predictor` to the
    registered id and is used in error messages.

    Attributes:
        name: id used in reports and errors.
        num_modes: number of joint scene modes L the predictor returns.
        supports_condition: True if the predictor reads ``snapshot.condition`` (the given
            future of one agent, :class:`~thomas_env.datatypes.Condition`) and forecasts the
            others given it; asking one that does not is a
            :class:`~thomas_env.errors.PredictorError`.
    """

    name: str = "predictor"
    num_modes: int = 1
    supports_condition: bool = False

    def predict(self, snapshot: Snapshot) -> JointPrediction:
        """Forecast the joint future of ``snapshot``'s agents.

        Returns:
            JointPrediction with trajectories (L, A, T, 2) [m] in the scene frame, where A is
            ``snapshot.num_agents`` (same order) and T is ``snapshot.future_steps``.
        """
        raise NotImplementedError

    def predict_batch(self, snapshots: Sequence[Snapshot]) -> list[JointPrediction]:
        """Forecast many snapshots; one :class:`JointPrediction` per snapshot, in order."""
        return [self.predict(s) for s in snapshots]

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r}>"


class FunctionPredictor(Predictor):
    """A predictor made from a plain function ``fn(snapshot) -> JointPrediction``."""

    def __init__(self, fn: Callable[[Snapshot], JointPrediction], name: str | None = None,
                 num_modes: int = 1, supports_condition: bool = False) -> None:
        self._fn = fn
        self.name = name or getattr(fn, "__name__", "function")
        self.num_modes = num_modes
        self.supports_condition = bool(supports_condition)

    def predict(self, snapshot: Snapshot) -> JointPrediction:
        return self._fn(snapshot)


def predictor_from_function(
    fn: Callable[[Snapshot], JointPrediction], name: str | None = None, num_modes: int = 1,
    supports_condition: bool = False,
) -> Predictor:
    """Wrap ``fn(snapshot) -> JointPrediction`` as a :class:`Predictor` (``supports_condition``:
    ``fn`` reads ``snapshot.condition``)."""
    return FunctionPredictor(fn, name=name, num_modes=num_modes,
                             supports_condition=supports_condition)


#: the paper tables a predictor can fill a row of (:mod:`thomas_env.evaluation.paper`)
PAPER_TABLES = ("table1", "table2")


@dataclass(frozen=True)
class PredictorSpec:
    """A registered predictor and its metadata (as Gymnasium's ``EnvSpec``): the one record
    the registry, ``thomas-env list``, ``thomas-env train`` and the paper tables read.

    Attributes:
        id: versioned id, ``name-vN``.
        entry_point: ``"module:attr"`` (imported lazily by :meth:`load`) or a callable
            returning a :class:`Predictor`.
        kwargs: default keyword arguments of the entry point.
        description: one line.
        trainer: ``"module:function"`` that trains it (``thomas-env train --predictor ID``,
            imported lazily), or None (not trainable from the CLI).
        checkpoint: the default checkpoint, or None (no weights). For the built-ins, a path
            relative to the folder holding the ``predictors`` package (the repository root),
            e.g. ``predictors/thomas/checkpoints/thomas-v0.pt``: their classes load it by
            default. For a plugin, what it was registered with.
        tables: the paper tables it fills a row of (``"table1"``, ``"table2"``; see
            :data:`thomas_env.evaluation.paper.TABLE1` and ``TABLE2``).
        builtin: one of :data:`BUILTINS`.
        source: where it was registered: ``"builtin"``, ``"register_predictor"`` or
            ``"entry point (<distribution> <version>)"``.
    """

    id: str
    entry_point: str | Callable[..., Predictor]
    kwargs: dict = field(default_factory=dict)
    description: str = ""
    trainer: str | None = None
    checkpoint: str | None = None
    tables: tuple[str, ...] = ()
    builtin: bool = False
    source: str = "register_predictor"

    def load(self) -> Callable[..., Predictor]:
        if callable(self.entry_point):
            return self.entry_point
        mod_name, _, attr = self.entry_point.partition(":")
        if not attr:
            raise ConfigError(
                f"entry point {self.entry_point!r} of {self.id!r} must be 'module:attr'"
            )
        try:
            mod = importlib.import_module(mod_name)
        except ImportError as e:
            raise ConfigError(f"cannot import {mod_name!r} for predictor {self.id!r}: {e}") from e
        try:
            factory = getattr(mod, attr)
        except AttributeError as e:
            raise ConfigError(f"{mod_name!r} has no attribute {attr!r} ({self.id!r})") from e
        _check_factory(self.id, factory, named=self.entry_point)
        return factory

    def to_dict(self) -> dict:
        """JSON-able record (``thomas-env list --json``): ``id``, ``description``,
        ``entry_point`` (a callable as ``module:qualname``), ``kwargs`` (values that are not
        JSON as their ``repr``), ``trainer``, ``tables`` (a list), ``checkpoint``, ``builtin``,
        ``source``."""
        ep = self.entry_point
        if callable(ep):
            ep = f"{getattr(ep, '__module__', '?')}:{getattr(ep, '__qualname__', repr(ep))}"
        kw = {k: v if isinstance(v, (str, int, float, bool, type(None))) else repr(v)
              for k, v in self.kwargs.items()}
        return {"id": self.id, "description": self.description, "entry_point": ep,
                "kwargs": kw, "trainer": self.trainer, "tables": list(self.tables),
                "checkpoint": self.checkpoint, "builtin": self.builtin, "source": self.source}


registry: dict[str, PredictorSpec] = {}
_entry_points_loaded = False


def _builtin(id: str, entry_point: str, description: str, *, trainer: str | None = None,
             checkpoint: str | None = None, tables: tuple[str, ...] = ()) -> PredictorSpec:
    return PredictorSpec(id, entry_point, {}, description, trainer=trainer,
                         checkpoint=checkpoint, tables=tables, builtin=True, source="builtin")


_THOMAS_TRAIN = "predictors.thomas.train:train"
_THOMAS_CKPT = "predictors/thomas/checkpoints/thomas-v0.pt"
_ABL = "predictors.ablations"

#: The built-in predictors with their metadata, registered idempotently at import: the one
#: table of them (``thomas-env list``, ``thomas-env train``, the paper tables and the
#: benchmark all read the registry this fills).
BUILTINS: dict[str, PredictorSpec] = {s.id: s for s in (
    _builtin("constant-velocity-v0", "predictors.constant_velocity:ConstantVelocityPredictor",
             "constant velocity from the last observed velocity (1 mode)"),
    _builtin("kinematic-ctra-v0", "predictors.kinematic:CTRAPredictor",
             "constant turn rate and acceleration, modes from a small set of "
             "accelerations/yaw rates"),
    _builtin("thomas-v0", "predictors.thomas:ThomasPredictor",
             "THOMAS: hierarchical heatmaps + MR sampling + learned scene-mode recombination "
             "(6 joint modes)",
             trainer=_THOMAS_TRAIN, checkpoint=_THOMAS_CKPT, tables=("table1", "table2")),
    _builtin("thomas-marginal-v0", "predictors.thomas:ThomasMarginalPredictor",
             "THOMAS before recombination: K=6 samples per agent paired by rank",
             trainer=_THOMAS_TRAIN, checkpoint=_THOMAS_CKPT, tables=("table2",)),
    _builtin("ilvm-v0", "predictors.ilvm:ILVMPredictor",
             "ILVM: implicit latent variable model on the shared encoder (uniform mode "
             "probabilities)",
             trainer="predictors.ilvm.train:train",
             checkpoint="predictors/ilvm/checkpoints/ilvm-v0.pt", tables=("table1",)),
    _builtin("scene-transformer-v0", "predictors.scene_transformer:SceneTransformerPredictor",
             "SceneTransformer-style joint decoder: F=6 futures with per-future agent "
             "self-attention",
             trainer="predictors.scene_transformer.train:train",
             checkpoint="predictors/scene_transformer/checkpoints/scene-transformer-v0.pt",
             tables=("table1",)),
    _builtin("scalar-marginal-v0", f"{_ABL}.predictor:ScalarMarginalPredictor",
             "ablation: scalar multimodal regression head, marginal loss",
             trainer=f"{_ABL}.train:train_scalar_marginal",
             checkpoint="predictors/ablations/checkpoints/scalar-marginal-v0.pt",
             tables=("table2",)),
    _builtin("scalar-joint-v0", f"{_ABL}.predictor:ScalarJointPredictor",
             "ablation: scalar multimodal regression head, joint (scene-level) loss",
             trainer=f"{_ABL}.train:train_scalar_joint",
             checkpoint="predictors/ablations/checkpoints/scalar-joint-v0.pt",
             tables=("table2",)),
    _builtin("heatmap-learned-marginal-v0", f"{_ABL}.predictor:HeatmapLearnedMarginalPredictor",
             "ablation: THOMAS heatmap + learned endpoint sampling, marginal loss",
             trainer=f"{_ABL}.train:train_learned_marginal",
             checkpoint="predictors/ablations/checkpoints/heatmap-learned-marginal-v0.pt",
             tables=("table2",)),
    _builtin("heatmap-learned-joint-v0", f"{_ABL}.predictor:HeatmapLearnedJointPredictor",
             "ablation: THOMAS heatmap + learned endpoint sampling, joint loss",
             trainer=f"{_ABL}.train:train_learned_joint",
             checkpoint="predictors/ablations/checkpoints/heatmap-learned-joint-v0.pt",
             tables=("table2",)),
    _builtin("thomas-collision-aware-v0", f"{_ABL}.predictor:CollisionAwarePredictor",
             "ablation: THOMAS heatmap + collision-aware algorithmic sampling (appendix)",
             checkpoint=_THOMAS_CKPT, tables=("table2",)),
    _builtin("thomas-conditional-v0", "predictors.thomas.conditional:ThomasConditionalPredictor",
             "THOMAS given one agent's future: the plan, in every agent's frame, added to its "
             "encoding; the ego follows the plan (conditional prediction)",
             trainer="predictors.thomas.conditional_train:train",
             checkpoint="predictors/thomas/checkpoints/thomas-conditional-v0.pt"),
    _builtin("thomas-realistic-v0", "predictors.thomas.predictor:ThomasRealisticPredictor",
             "not in the paper: thomas-v0's model trained on the realistic generated set "
             "(randomised maps, parked and queued cars, pedestrians; 6 epochs, seed 0)",
             trainer=_THOMAS_TRAIN,
             checkpoint="predictors/thomas/checkpoints/thomas-realistic-v0.pt"),
    _builtin("ilvm-realistic-v0", "predictors.ilvm.predictor:ILVMRealisticPredictor",
             "not in the paper: ilvm-v0's model trained on the realistic generated set "
             "(6 epochs, seed 0, as thomas-realistic-v0)",
             trainer="predictors.ilvm.train:train",
             checkpoint="predictors/ilvm/checkpoints/ilvm-realistic-v0.pt"),
    _builtin("scene-transformer-realistic-v0",
             "predictors.scene_transformer.predictor:SceneTransformerRealisticPredictor",
             "not in the paper: scene-transformer-v0's model trained on the realistic "
             "generated set (6 epochs, seed 0, as thomas-realistic-v0)",
             trainer="predictors.scene_transformer.train:train",
             checkpoint="predictors/scene_transformer/checkpoints/"
                        "scene-transformer-realistic-v0.pt"),
    _builtin("thomas-realistic-v1", "predictors.thomas.predictor:ThomasRealisticV1Predictor",
             "not in the paper: thomas-realistic-v0's recipe with the map-crop augmentation "
             "(training also sees agents off the lane graph; 6 epochs, seed 0)",
             trainer=_THOMAS_TRAIN,
             checkpoint="predictors/thomas/checkpoints/thomas-realistic-v1.pt"),
    _builtin("thomas-occupancy-aware-v0",
             "predictors.thomas.predictor:ThomasOccupancyAwarePredictor",
             "not in the paper: thomas-v0 whose sampler picks 2..K avoid the other agents' "
             "first-pick trajectories (occupancy-aware sampling)",
             checkpoint=_THOMAS_CKPT),
)}


def register_predictor(
    id: str,
    entry_point: str | Callable[..., Predictor],
    *,
    description: str = "",
    override: bool = False,
    trainer: str | None = None,
    tables: Sequence[str] | None = None,
    checkpoint: str | None = None,
    **kwargs,
) -> None:
    """Register ``id`` (``name-vN``) bound to ``entry_point`` (``"module:attr"`` or a callable).

    Args:
        id: versioned id.
        entry_point: ``"module:attr"`` (imported when first made) or a callable.
        description: one line, shown by ``thomas-env list``.
        override: replace a different registration of ``id``.
        trainer: ``"module:function"`` training it (``thomas-env train``; see
            :mod:`thomas_env.commands.train` for the signature).
        tables: paper tables (:data:`PAPER_TABLES`) it adds a row to in
            ``thomas-env benchmark``.
        checkpoint: its default checkpoint; recorded in the spec and, as before, passed to
            the entry point as its ``checkpoint=`` default.
        **kwargs: other default keyword arguments of the entry point.

    Re-registering the same id with the same entry point and kwargs is a no-op (idempotent;
    metadata given then must match the registered one); anything different needs
    ``override=True``.
    """
    if not _ID_RE.match(id):
        raise ConfigError(f"predictor id {id!r} must look like 'name-v0' (versioned)")
    old = registry.get(id)
    if not isinstance(entry_point, str):  # a string is checked when first loaded
        _check_factory(id, entry_point)
    if trainer is not None and ":" not in str(trainer):
        raise ConfigError(f"trainer {trainer!r} of {id!r} must be 'module:function'")
    if isinstance(tables, str):
        tables = (tables,)
    tables = None if tables is None else tuple(tables)
    bad = [t for t in tables or () if t not in PAPER_TABLES]
    if bad:
        raise ConfigError(f"tables of {id!r}: unknown {bad}; known: {list(PAPER_TABLES)}")
    if checkpoint is not None:
        checkpoint = str(checkpoint)
        kwargs = {"checkpoint": checkpoint, **kwargs}
    if old is not None and not override:
        same_meta = all(new is None or new == was for new, was in (
            (trainer, old.trainer), (tables, old.tables), (checkpoint, old.checkpoint)))
        if old.entry_point == entry_point and old.kwargs == kwargs and same_meta:
            return
        raise ConfigError(
            f"predictor {id!r} is already registered to {old.entry_point!r}"
            + ("" if old.entry_point != entry_point or old.kwargs != kwargs
               else " with other metadata") + "; pass override=True"
        )
    registry[id] = PredictorSpec(id, entry_point, dict(kwargs), description, trainer=trainer,
                                 checkpoint=checkpoint, tables=tables or ())


def _check_factory(id: str, entry_point, *, named: str | None = None) -> None:
    """:class:`ConfigError` unless ``entry_point`` (given, or imported from the
    ``"module:attr"`` string ``named``) is a predictor class or factory: not an object that
    cannot be called, and not a bare ``snapshot -> JointPrediction`` function, which would be
    called as a factory with keyword arguments and fail with a ``TypeError``."""
    if not callable(entry_point):
        if named is not None:
            raise ConfigError(f"entry point {named!r} of {id!r} is a "
                              f"{type(entry_point).__name__}, not a Predictor class or factory")
        raise ConfigError(
            f"entry point of {id!r} is a {type(entry_point).__name__} instance: pass the class "
            "or a factory (entry_point=lambda: obj) or a 'module:attr' string, not an object")
    if not isinstance(entry_point, type) and _is_plain_function(entry_point):
        raise ConfigError(
            f"entry point of {id!r} is a function {getattr(entry_point, '__name__', '')!r}, "
            "not a predictor factory: wrap a snapshot -> JointPrediction function with "
            "thomas_env.predictor_from_function (entry_point=lambda: "
            "predictor_from_function(fn)), or pass a Predictor class or a factory that takes "
            "keyword arguments only")


def _is_plain_function(fn) -> bool:
    """True for a function with a required positional parameter (``fn(snapshot)``): that is a
    bare predict function, not a factory (factories are called with keyword arguments)."""
    import inspect

    try:
        params = list(inspect.signature(fn).parameters.values())
    except (TypeError, ValueError):
        return False
    return any(p.default is inspect.Parameter.empty
               and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) for p in params)


def _load_entry_points() -> None:
    """Register every ``thomas_env.predictors`` entry point not registered yet (without
    importing it), then bind the ``thomas_env.trainers`` entry points (name: predictor id,
    value: ``"module:function"``) to the registered predictors that have no trainer."""
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in registry:
            continue
        register_predictor(ep.name, ep.value, description=f"plugin from {ep.value}")
        registry[ep.name] = replace(registry[ep.name],
                                                source=f"entry point ({_dist_name(ep)})")
    for ep in metadata.entry_points(group=TRAINER_ENTRY_POINT_GROUP):
        spec = registry.get(ep.name)
        if spec is not None and spec.trainer is None and ":" in ep.value:
            registry[ep.name] = replace(spec, trainer=ep.value)


def _dist_name(ep) -> str:
    dist = getattr(ep, "dist", None)
    if dist is None:
        return ep.value
    return f"{dist.metadata['Name'] or dist.name} {dist.version}"


def refresh_entry_points() -> None:
    """Re-scan installed packages for ``thomas_env.predictors`` entry points."""
    global _entry_points_loaded
    _entry_points_loaded = False
    _load_entry_points()


def list_predictors() -> list[str]:
    """Every registered id, built-ins and discovered plugins, sorted."""
    _load_entry_points()
    return sorted(registry)


def predictor_specs() -> list[PredictorSpec]:
    """The :class:`PredictorSpec` of every registered predictor (built-ins and discovered
    plugins), sorted by id."""
    _load_entry_points()
    return [registry[k] for k in sorted(registry)]


def predictor_spec(id: str) -> PredictorSpec:
    """The :class:`PredictorSpec` registered as ``id`` (built-ins and entry-point plugins).

    Raises:
        ConfigError: unknown id (the message lists the registered ones).
    """
    _load_entry_points()
    spec = registry.get(id)
    if spec is None:
        known = ", ".join(sorted(registry))
        raise ConfigError(f"unknown predictor {id!r}; registered: {known}")
    return spec


def place_predictor(p: Predictor, device: str | None, precision: str | None) -> Predictor:
    """``p`` moved to torch ``device`` (``"cpu"``, ``"cuda"``, ``"cuda:N"``, ``"auto"``) with
    ``precision`` (``"32"``, ``"bf16-mixed"``) by its ``to_device(device, precision)`` method,
    which the learned predictors have; a predictor without one (no model: the kinematic
    baselines) is returned as it is and runs on the CPU. None for both: unchanged."""
    if device is None and precision is None:
        return p
    move = getattr(p, "to_device", None)
    if callable(move):
        return move(device or "cpu", precision) or p
    return p


def with_predict_batch(obj, name: str | None = None):
    """``obj`` if it has ``predict_batch``; an object with ``predict`` only (not a
    :class:`Predictor` subclass) wrapped so that ``predict_batch`` calls ``predict`` once per
    snapshot (its ``name``, ``num_modes`` and ``supports_condition`` kept)."""
    if callable(getattr(obj, "predict_batch", None)) or not callable(getattr(obj, "predict",
                                                                            None)):
        return obj
    return FunctionPredictor(obj.predict, name=name or getattr(obj, "name", None)
                             or type(obj).__name__,
                             num_modes=int(getattr(obj, "num_modes", 1) or 1),
                             supports_condition=bool(getattr(obj, "supports_condition", False)))


def make_predictor(id: str, **kwargs) -> Predictor:
    """Instantiate the predictor registered as ``id`` with ``kwargs`` over its defaults."""
    spec = predictor_spec(id)
    ctor = spec.load()
    obj = ctor(**{**spec.kwargs, **kwargs})
    if not isinstance(obj, Predictor):
        if callable(obj) and not hasattr(obj, "predict"):
            obj = FunctionPredictor(obj, name=id)
        elif not hasattr(obj, "predict"):
            raise PredictorError(
                f"entry point returned {type(obj).__name__}, which has no predict()",
                predictor=id,
            )
        else:
            obj = with_predict_batch(obj, name=id)
    try:
        obj.name = id
    except AttributeError:
        pass
    return obj


def _failure_in(predictor, name: str, snaps: Sequence[Snapshot],
                err: BaseException) -> PredictorError:
    """Re-run ``snaps`` one by one to name the case that raises ``err``."""
    if len(snaps) > 1:
        for snap in snaps:
            try:
                predictor.predict(snap)
            except Exception as e:  # noqa: BLE001 - any failure of user code is reported
                msg = e.message if isinstance(e, PredictorError) else f"{type(e).__name__}: {e}"
                fld = e.field if isinstance(e, PredictorError) and e.field else "predict"
                return PredictorError(f"raised {msg}", predictor=name, case=snap.scene_id,
                                      step=snap.step, field=fld)
    if len(snaps) == 1:
        msg = err.message if isinstance(err, PredictorError) else f"{type(err).__name__}: {err}"
        fld = err.field if isinstance(err, PredictorError) and err.field else "predict"
        return PredictorError(f"raised {msg}", predictor=name, case=snaps[0].scene_id,
                              step=snaps[0].step, field=fld)
    cases = f"{snaps[0].scene_id}..{snaps[-1].scene_id}" if snaps else None
    return PredictorError(f"predict_batch raised {type(err).__name__}: {err}",
                          predictor=name, case=cases, field="predict_batch")


def call_predictor(predictor, snapshots: Sequence[Snapshot], name: str | None = None,
                   *, batch: bool = True) -> list:
    """``predictor.predict_batch(snapshots)`` (or ``[predict(snapshot)]`` with ``batch=False``
    and one snapshot), with any exception re-raised as a :class:`PredictorError` naming the
    predictor and the case (a failing batch is re-run one snapshot at a time to find it).
    Nothing is checked; see :func:`checked_predict_batch`."""
    name = name or str(getattr(predictor, "name", type(predictor).__name__))
    snaps = list(snapshots)
    conditioned = [s for s in snaps if s.condition is not None]
    if conditioned and not getattr(predictor, "supports_condition", False):
        raise PredictorError(
            "does not support conditional prediction (supports_condition is False); use one "
            "that does, e.g. constant-velocity-v0, kinematic-ctra-v0 or thomas-conditional-v0",
            predictor=name, case=conditioned[0].scene_id, step=conditioned[0].step,
            field="condition")
    try:
        if not batch:
            if len(snaps) != 1:
                raise ValueError("batch=False takes exactly one snapshot")
            return [predictor.predict(snaps[0])]
        return predictor.predict_batch(snaps)
    except PredictorError as e:
        if e.predictor is not None and e.case is not None:
            raise
        raise _failure_in(predictor, name, snaps, e) from e
    except Exception as e:  # noqa: BLE001 - user code
        raise _failure_in(predictor, name, snaps, e) from e


def check_predictions(preds, snapshots: Sequence[Snapshot], name: str) -> list[JointPrediction]:
    """Check a predictor's answer for ``snapshots``: one :class:`JointPrediction` per snapshot,
    each passing :meth:`JointPrediction.validate` (shapes, finite values, probabilities).

    Raises:
        PredictorError: naming the predictor, the case, the step and the field.
    """
    snaps = list(snapshots)
    if not isinstance(preds, Sequence) or len(preds) != len(snaps):
        n = len(preds) if isinstance(preds, Sequence) else type(preds).__name__
        raise PredictorError(
            f"predict_batch returned {n} predictions for {len(snaps)} snapshots",
            predictor=name, case=snaps[0].scene_id if snaps else None, field="predict_batch",
        )
    for snap, p in zip(snaps, preds, strict=True):
        if not isinstance(p, JointPrediction):
            raise PredictorError(f"returned {type(p).__name__}, not a JointPrediction",
                                 predictor=name, case=snap.scene_id, step=snap.step,
                                 field="predict")
        p.validate(snap.num_agents, snap.future_steps, predictor=name, case=snap.scene_id,
                   step=snap.step)
        if snap.condition is not None:
            _check_follows_condition(p, snap, name)
    return list(preds)


def follow_condition(pred: JointPrediction, snapshot: Snapshot) -> JointPrediction:
    """``pred`` with the conditioned agent's forecast replaced by the given path in every mode
    (headings: the condition's, else estimated from the path,
    :func:`thomas_env.geometry.estimate_yaw`); ``pred`` itself when there is no condition.

    For predictors that pass the ego's given future through (``constant-velocity-v0``,
    ``kinematic-ctra-v0``) and for learned ones, whose raw output for the ego is replaced."""
    c = snapshot.condition
    if c is None:
        return pred
    import dataclasses

    from thomas_env.geometry.yaw import estimate_yaw

    tr = np.array(pred.trajectories, dtype=np.float64, copy=True)
    tr[:, c.agent] = c.xy[None]
    yaw_c = c.yaw if c.yaw is not None else estimate_yaw(
        c.xy, snapshot.current_yaw[c.agent], snapshot.current_xy[c.agent], dt=snapshot.dt)
    yaw = None
    if pred.yaw is not None:
        yaw = np.array(pred.yaw, dtype=np.float64, copy=True)
        yaw[:, c.agent] = yaw_c[None]
    valid = None
    if pred.agent_valid is not None:
        valid = np.array(pred.agent_valid, dtype=bool, copy=True)
        valid[c.agent] = True
    kw = {"trajectories": tr, "yaw": yaw, "agent_valid": valid}
    if pred.marginal_trajectories is not None:
        m = np.array(pred.marginal_trajectories, dtype=np.float64, copy=True)
        m[c.agent] = c.xy[None]
        kw["marginal_trajectories"] = m
    return dataclasses.replace(pred, **kw)


#: [m] how far a conditional forecast of the conditioned agent may stray from the given path
CONDITION_TOLERANCE = 1e-3


def _check_follows_condition(pred: JointPrediction, snap: Snapshot, name: str) -> None:
    """The conditioned agent's forecast must be the given path in every mode (it is not
    predicted: it is given)."""
    c = snap.condition
    tr = np.asarray(pred.trajectories)[:, c.agent]  # (L, T, 2)
    err = float(np.abs(tr - c.xy[None]).max()) if tr.size else 0.0
    if err > CONDITION_TOLERANCE:
        raise PredictorError(
            f"the conditioned agent's forecast is {err:.3g} m off the given path (it must "
            f"follow it in every mode, within {CONDITION_TOLERANCE} m)", predictor=name,
            case=snap.scene_id, step=snap.step, field="trajectories")


def checked_predict_batch(predictor, snapshots: Sequence[Snapshot],
                          name: str | None = None, *, batch: bool = True
                          ) -> list[JointPrediction]:
    """The one checked predictor call of the package (the evaluation runner and the
    environments use it, as Gymnasium's passive checker wraps ``make()``):
    :func:`call_predictor` then :func:`check_predictions`.

    Args:
        predictor: any object with ``predict`` / ``predict_batch``.
        snapshots: what to predict.
        name: the predictor's name in errors (default: its ``name``).
        batch: call ``predict_batch`` (default), or ``predict`` on the single snapshot.

    Returns:
        The predictions, in the order of ``snapshots``.

    Raises:
        PredictorError: the predictor raised, or returned something malformed.
    """
    name = name or str(getattr(predictor, "name", type(predictor).__name__))
    return check_predictions(call_predictor(predictor, snapshots, name, batch=batch),
                             snapshots, name)


def register_builtins() -> None:
    """Register the built-in predictors that are not registered (safe to call more than once;
    an id re-registered with ``override=True`` keeps its new registration)."""
    for pid, spec in BUILTINS.items():
        registry.setdefault(pid, spec)


register_builtins()
