"""The one exception users see: bad input, said in one line."""


class InputError(ValueError):
    """Bad input: the message says what is wrong, where, and what to do.

    The CLI prints it as one line and exits with status 2; library callers can catch it.
    """
