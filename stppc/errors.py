"""Errors raised on bad input: each names the config key and the offending value."""

from contextlib import contextmanager

__all__ = ["ConfigError", "as_typed"]


class ConfigError(ValueError):
    """An invalid configuration value."""

    def __init__(self, key: str, value, reason: str):
        self.key = key
        self.value = value
        self.reason = reason
        super().__init__(f"invalid config {key}={value!r}: {reason}")

    def __reduce__(self):  # picklable, so it can come back from joblib/submitit workers
        return (type(self), (self.key, self.value, self.reason))


def as_typed(alias: str, typed: str):
    """A context manager: a :class:`ConfigError` raised in the block about a key under
    ``alias`` (the node a stage builds a run from, e.g. ``controller`` for the baseline's run)
    names the key the user typed under ``typed`` (``baseline.T_p``, not ``controller.T_p``),
    also where its reason names a sibling key."""
    @contextmanager
    def block():
        try:
            yield
        except ConfigError as exc:
            if exc.key != alias and not str(exc.key).startswith(f"{alias}."):
                raise
            key = typed + str(exc.key)[len(alias):]
            reason = str(exc.reason).replace(f"{alias}.", f"{typed}.")
            raise ConfigError(key, exc.value, reason) from None

    return block()
