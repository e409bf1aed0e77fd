"""Error types. Anything derived from :class:`ArRelightError` is a user-facing error: the CLI
prints its message on one line and exits with status 2, without a traceback."""


class ArRelightError(Exception):
    """Base of the errors caused by input (files, arguments), not by a bug."""


class InputError(ArRelightError):
    """A file, field or argument is missing or wrong.

    Parameters
    ----------
    what : str
        The file path, manifest field or argument name at fault.
    problem : str
        What is wrong with it, quoting the actual value.
    options : tuple of (name, text)
        Other parameters the problem names as a way out, each by ``text`` in it
        (``("repair", "repair=True")``): the CLI writes their flags there instead.
    """

    def __init__(self, what, problem, options=()):
        self.what = str(what)
        self.problem = problem
        self.options = tuple(options)
        super().__init__(f"{self.what}: {problem}")


class ShapeError(ArRelightError, ValueError):
    """An array argument has the wrong shape or dtype."""


class ParameterError(InputError):
    """A library function's parameter has a bad value.

    ``what`` is the parameter's own name (``grid``, ``sources``, ``port``): the library never
    names a command-line flag. The CLI maps the name to its flag (``--grid``) when the value
    came from one.
    """


def one_line(error, limit=None):
    """An error's (or any text's) message on one line: its lines joined with " | ", runs of
    spaces as one; its type's name when it says nothing; cut to ``limit`` characters with
    "..." where given. A refusal quoting a library's own text stays one line.

    >>> one_line(ValueError("bad file:\n  line 3 unreadable\n"))
    'bad file: | line 3 unreadable'
    """
    lines = (" ".join(line.split()) for line in str(error).splitlines())
    text = " | ".join(line for line in lines if line)
    if not text and isinstance(error, BaseException):
        text = type(error).__name__
    return text if limit is None or len(text) <= limit else text[:limit - 3] + "..."
