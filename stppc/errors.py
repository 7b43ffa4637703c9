"""Errors raised on bad input: each names the config key and the offending value."""


class ConfigError(ValueError):
    """An invalid configuration value."""

    def __init__(self, key: str, value, reason: str):
        self.key = key
        self.value = value
        self.reason = reason
        super().__init__(f"invalid config {key}={value!r}: {reason}")

    def __reduce__(self):  # picklable, so it can come back from joblib/submitit workers
        return (type(self), (self.key, self.value, self.reason))
