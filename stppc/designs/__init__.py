"""The benchmark controller designs beside STPPC (baseline PTFTC, lcppc, awbs)."""

__all__ = ['awbs', 'baseline', 'lcppc']
