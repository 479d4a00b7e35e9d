"""User-facing errors: each carries one line that names the bad value."""


class PolishError(Exception):
    """An error the CLI reports as one line and a non-zero exit, without a traceback."""


class ConfigError(PolishError):
    """A configuration value is missing, unknown, of the wrong type or impossible."""


class EnvError(PolishError):
    """An environment id is unknown or its simulator state can't be snapshotted."""


class PolicyError(PolishError):
    """A policy file can't be loaded or doesn't fit the environment."""


class CheckpointError(PolishError):
    """A checkpoint is missing, corrupt, or belongs to another run."""


class NumericalError(PolishError):
    """A NaN or inf appeared in data, losses, gradients or weights."""


def first_line(exc: BaseException, limit: int = 200) -> str:
    """An exception's message cut to its first line (what a one-line error shows of it)."""
    text = str(exc).strip()
    return text.splitlines()[0][:limit] if text else type(exc).__name__


def need(ok: bool, key: str, value, why: str) -> None:
    """Raise ``ConfigError("config key <key> = <value>: <why>")`` unless ``ok``: every config
    check uses it."""
    if not ok:
        raise ConfigError(f"config key {key} = {value!r}: {why}")
