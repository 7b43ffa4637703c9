"""Configuration: the one compose and load path, the schemas, problem building and validation."""

__all__ = ['loader', 'scenario', 'schema']
