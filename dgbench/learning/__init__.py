"""Learned components and their training: the object pose predictor (torch lives here only)."""
