"""predictors/common."""
