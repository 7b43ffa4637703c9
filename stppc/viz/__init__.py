"""Figures and their matplotlib style (presentation only)."""

__all__ = ['figures', 'robustness']
