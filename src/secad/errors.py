"""Errors that the command line turns into a one-line message and a non-zero exit."""

from __future__ import annotations


class SecadError(Exception):
    """A problem with the user's input or environment, reported as `secad: error: <message>`.

    The message names the input and the problem; no traceback is shown for these.
    """


class InputError(SecadError):
    """An input file or folder is missing, empty, corrupt or of the wrong kind."""

    def __init__(self, path: object, problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")

    def __reduce__(self) -> tuple[type[InputError], tuple[str, str]]:
        # Raised in worker processes too: pickle the arguments, not the formatted message.
        return (type(self), (self.path, self.problem))


class OutputError(SecadError):
    """An output file or folder could not be written; nothing partial was left in its place.

    `errno` is the operating system's error code when there was one.
    """

    def __init__(self, path: object, problem: str, errno: int | None = None) -> None:
        self.path = str(path)
        self.problem = problem
        self.errno = errno
        super().__init__(f"{self.path}: {problem}")

    def __reduce__(self) -> tuple[type[OutputError], tuple[str, str, int | None]]:
        # Raised in worker processes too: pickle the arguments, not the formatted message.
        return (OutputError, (self.path, self.problem, self.errno))


class ConfigError(SecadError):
    """A configuration field has a value it cannot take. The message names the field as the
    dataclass spells it; the command line, which knows its flags, renames it (`flag_error`)."""

    def __init__(self, config: str, field: str, problem: str) -> None:
        self.config = config
        self.field = field
        self.problem = problem
        super().__init__(f"{config}.{field}: {problem}")

    def __reduce__(self) -> tuple[type[ConfigError], tuple[str, str, str]]:
        return (type(self), (self.config, self.field, self.problem))
