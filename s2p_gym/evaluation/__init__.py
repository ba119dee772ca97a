"""Evaluation: image quality of the generator (and, later, offline RL scores)."""
