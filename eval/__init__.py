"""Evaluation: runner, metrics, reports."""
