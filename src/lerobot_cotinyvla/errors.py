"""The project's own input errors: what `cotinyvla` prints as one line instead of a traceback.

Each names the field, file or argument at fault and what was expected. They subclass the built-in
errors they refine (`ValueError`, `FileExistsError`, `FileNotFoundError`), so callers that catch
those keep working; any other exception, from torch, numpy or LeRobot, keeps its traceback.
"""


class InputError(ValueError):
    """A value the user gave (an argument, a config field, a dataset's content) that cannot be used."""


class OutputExistsError(InputError, FileExistsError):
    """A command would overwrite a file or folder it did not create."""


class InputNotFoundError(InputError, FileNotFoundError):
    """A file or folder the user named is missing or is not what the command needs."""
