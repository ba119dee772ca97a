"""Behaviour policies: the state-based SAC that makes the expert and mixed datasets."""
