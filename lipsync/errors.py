"""Exceptions raised for bad user input.

Every error a user can cause with a file, a sheet or a config value is an
:class:`InputError` whose message names the offending file (or utterance/clip id)
and says what is wrong, so the workflow can show it as is.
"""


class InputError(ValueError):
    """Bad user input: a file, sheet row or setting that cannot be used.

    Parameters
    ----------
    message : str
        What is wrong and, where it helps, how to fix it.
    path : str or os.PathLike, optional
        The file (or id) the problem is in; prefixed to the message.
    """

    def __init__(self, message, path=None):
        self.path = None if path is None else str(path)
        super().__init__(message if path is None else f"{path}: {message}")


class ConvergenceError(RuntimeError):
    """An iterative method did not converge; the message says which setting to change."""
