"""THOMAS Table 2 ablations (see :mod:`predictors.ablations.predictor` for the plugin ids).

The pieces every endpoint-regression baseline shares live in :mod:`predictors.common.endpoint`
and the shared trainer in :mod:`predictors.common.baseline_training` (used by ILVM,
SceneTransformer and THOMAS too).
"""
