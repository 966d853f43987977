"""Figures (matplotlib), one module per concept."""
