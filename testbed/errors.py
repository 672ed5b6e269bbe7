"""The project's error types: what is the user's mistake, as opposed to a failure.

Every command exits with code 2 on :class:`BadInput` (its message names the file, the key and
what is allowed) and with code 1 on anything else, which is a failure of the testbed itself.
"""

from __future__ import annotations

__all__ = ["BadInput", "Terminated"]


class BadInput(ValueError):
    """Bad input: a file, key, option or value the user gave that is not allowed.

    The message is one line naming the file (or option), the key and what is allowed. It derives
    from :class:`ValueError` so that code which validates with ``ValueError`` keeps working.
    """


class Terminated(BaseException):
    """The process received SIGTERM; raised where it is caught, so that clean-up code runs.

    Like :class:`KeyboardInterrupt` it is no :class:`Exception`: a handler of failures does not
    swallow it. Commands exit with code 143 on it.
    """
