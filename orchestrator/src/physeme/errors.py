"""The root of Physeme's exception hierarchy.

Every error a user can cause (a bad file, a bad request, a worker that cannot
start) is a :class:`PhysemeError` with a message that says what and where; the
CLI turns it into one line on stderr and a non-zero exit code, never a
traceback.
"""


class PhysemeError(Exception):
    """An error with a message meant for the person who caused it."""

    exit_code: int = 1
