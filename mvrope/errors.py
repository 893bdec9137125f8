"""The project's one exception hierarchy.

The command line turns any :class:`MvropeError` into a one-line message and exit status 2;
every other exception is a bug and keeps its traceback.
"""


class MvropeError(Exception):
    """Base class of all expected, user-facing errors (bad input, bad config)."""


class ConfigError(MvropeError):
    """A scene or run configuration is invalid (unknown key, wrong type, value out of range)."""


class InputFileError(MvropeError):
    """An input file is missing, unreadable or malformed. The message names the file."""

    def __init__(self, path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")

    def __reduce__(self):
        # Rebuilt from (path, problem), not from the message: a worker process's error must reach
        # the parent (multiprocessing pickles it; unpickling from args alone fails and the pool hangs).
        return type(self), (self.path, self.problem)


class RenderBackendError(MvropeError):
    """No headless OpenGL backend could be started."""


class WorkerLostError(MvropeError):
    """A worker process of a data-set run died (killed, out of memory); what it had finished is kept."""
