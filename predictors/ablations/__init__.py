"""THOMAS Table 2 ablations (see :mod:`predictors.ablations.predictor` for the plugin ids).

Also home of the pieces every endpoint-regression baseline shares
(:mod:`predictors.ablations.endpoint`), used by ILVM and SceneTransformer too.
"""
