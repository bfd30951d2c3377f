"""predictors/thomas."""
