"""Errors that the command line turns into a one-line message and a non-zero exit."""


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
