"""Evaluation: result writers in the devkit formats and the devkit's own evaluators."""
