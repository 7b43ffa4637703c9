"""Results on disk: parquet and JSON io, atomic commit and locks, tracking of runs, the catalog and the runs command line."""

__all__ = ['catalog', 'commit', 'io', 'runs', 'tracking']
