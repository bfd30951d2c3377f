"""Predictor plugins (torch lives only here). Each subpackage registers one or more ids."""
