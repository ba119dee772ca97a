"""Offline datasets: building them as local Minari datasets and reading them fast."""
