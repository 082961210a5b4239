"""Evaluation: result writers in the devkit formats, the devkit's own evaluators and a view of
chosen key frames for them."""
